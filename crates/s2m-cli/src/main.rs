//! `s2m` — the command-line tool. Exit codes: 0 success, 1 error (one line on stderr, the
//! cause chain joined by ": "), 2 usage error (from clap), 130 interrupted (Ctrl-C; nothing
//! partial is left behind).

use std::fs::File;
use std::io::{BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

mod batch;
mod outputs;
mod progress;

use anyhow::{Context, Result, bail};
use clap::{CommandFactory, Parser, Subcommand, ValueEnum};
use ndarray::{Array1, Array3, Array4, ArrayD, Axis, Ix1};
use ndarray_npy::WriteNpyExt;

use s2m::core::audio::Downmix;
use s2m::core::diffusion::SamplerKind;
use s2m::core::export::Skeleton;
use s2m::core::pipeline::{AudioInput, GenerateOptions, Model, Motion};
use s2m::core::windowed::WindowOptions;
use s2m::{Device, Generator};

#[derive(Parser, Debug)]
#[command(
    name = "s2m",
    version,
    about = "Speech in, upper-body and hand motion out (30 fps SMPL-X axis-angle)."
)]
struct Cli {
    /// Log more (repeat for more detail); RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Generate motion from an audio file: .npy/.npz/.bvh/.glb/.json/.html outputs.
    Generate(GenerateArgs),
    /// Generate for every audio file in a folder or list; skips done outputs, carries on past
    /// bad inputs and lists the failures at the end (exit 1 if any).
    Batch(BatchArgs),
    /// Write the raw Kaldi log-mel fbank [frames, 80] (16 kHz, before gcmvn).
    Fbank {
        /// Input audio: WAV, FLAC, MP3 or OGG/Vorbis, any rate, any channels.
        audio: PathBuf,
        /// Output .npy: [frames, 80] float32.
        #[arg(short, long)]
        output: PathBuf,
        /// How channels become mono.
        #[arg(long, value_enum, default_value_t = DownmixArg::Average)]
        downmix: DownmixArg,
    },
    /// Write the prosody vector (length E) the encoder computes for an audio file.
    Prosody {
        /// Input audio: WAV, FLAC, MP3 or OGG/Vorbis, any rate, any channels.
        audio: PathBuf,
        /// Model file (.safetensors written by weights-export). Without it, the demo model
        /// bundled in this binary (`s2m info` describes it).
        #[arg(long)]
        model: Option<PathBuf>,
        /// Output .npy: [E] float32.
        #[arg(short, long)]
        output: PathBuf,
        /// How channels become mono.
        #[arg(long, value_enum, default_value_t = DownmixArg::Average)]
        downmix: DownmixArg,
    },
    /// Print a model's config, parameter count, provenance and licence.
    Info {
        /// Model file (.safetensors written by weights-export). Without it, the demo model
        /// bundled in this binary is described.
        model: Option<PathBuf>,
        /// Print the full config as JSON.
        #[arg(long)]
        json: bool,
    },
}

#[derive(clap::Args, Debug)]
struct GenerateArgs {
    /// Input audio: WAV, FLAC, MP3 or OGG/Vorbis, any sample rate, any channels, any length.
    audio: PathBuf,
    /// Output file(s), format by extension, repeatable: .npy (raw [frames, 129] float32, or
    /// [samples, frames, 129] with --num-samples > 1), .npz (BEAT2/SMPL-X poses [T, 165]),
    /// .bvh (Blender), .glb (glTF 2.0 skeleton animation), .json (per-frame quaternions),
    /// .html (a self-contained 3D preview with the audio). With --num-samples K > 1 every
    /// format but .npy writes K files, NAME-0.EXT … NAME-(K-1).EXT.
    #[arg(short, long, required = true)]
    output: Vec<PathBuf>,
    #[command(flatten)]
    common: CommonArgs,
    /// Injected noise .npy: x_T [frames, 129], or [K+1, frames, 129] = x_T then each step's z
    /// (audio that fits one window only).
    #[arg(long)]
    noise: Option<PathBuf>,
    /// Prosody vector .npy (length E) to use instead of the encoder's output (every window;
    /// a model with frame features still takes those from the speech).
    #[arg(long, conflicts_with = "style")]
    prosody: Option<PathBuf>,
    /// Live mode: generate the file as a live stream (`s2m::LiveStream`) would, pushing 40 ms
    /// chunks: short windows with the past pinned, the motion 0.1 s behind the audio (README
    /// "Live mode"). What an app gets from live mode, for a preview. --steps defaults to 10;
    /// --window, --overlap and --crossfade do not apply.
    #[arg(long, conflicts_with = "noise")]
    live: bool,
    /// Style reference audio (any format, up to 10 minutes): the motion takes the prosody
    /// vector of this recording while its timing comes from the speech (for a model with frame
    /// features, every frame's features are still the speech's). Without frame features this
    /// swaps the prosody vector alone.
    #[arg(long)]
    style: Option<PathBuf>,
}

/// Options shared by `generate` and `batch`.
#[derive(clap::Args, Debug)]
struct CommonArgs {
    /// Model file (.safetensors written by weights-export). Without it, the demo model
    /// bundled in this binary (`s2m info` describes it).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Diffusion steps kept (DDIM default: 20; DDPM default: all 1000).
    #[arg(long)]
    steps: Option<usize>,
    /// The reverse process. The default, DDIM with 20 steps, was chosen by measurement on the
    /// bundled model (README "Choosing the sampler"); ddpm with all 1000 steps is the paper's.
    #[arg(long, value_enum, default_value_t = SamplerArg::Ddim)]
    sampler: SamplerArg,
    /// DDIM η (default 0 = deterministic); only with --sampler ddim.
    #[arg(long, allow_hyphen_values = true)]
    eta: Option<f32>,
    /// Classifier-free guidance scale (default: the model's, 2.5).
    #[arg(long, allow_hyphen_values = true)]
    guidance: Option<f32>,
    /// Seed of the portable noise generator (sample b uses seed + b).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Number of motion samples for the same audio (different noise each).
    #[arg(long, default_value_t = 1)]
    num_samples: usize,
    /// Window length in seconds for long audio (default: the model's maximum, 10 s for the
    /// bundled model). Audio up to one window is one sampling call.
    #[arg(long)]
    window: Option<f64>,
    /// Seconds each window shares with the previous one: its first overlap − crossfade
    /// seconds are inpainted from the previous window, the rest crossfaded. Must be shorter
    /// than the window.
    #[arg(long, default_value_t = 1.0)]
    overlap: f64,
    /// Linear crossfade at the end of each shared stretch, in seconds; shorter than --overlap
    /// (0: none). Default: the library's 0.5 s (15 frames at 30 fps), or half the overlap when
    /// that is shorter.
    #[arg(long)]
    crossfade: Option<f64>,
    /// Where to run the sampler. auto: a hardware GPU if there is one, else the CPU.
    /// gpu: any adapter, a software one (lavapipe) included.
    #[arg(long, value_enum, default_value_t = DeviceArg::Auto)]
    device: DeviceArg,
    /// How channels become mono.
    #[arg(long, value_enum, default_value_t = DownmixArg::Average)]
    downmix: DownmixArg,
    /// SMPL-X model file (SMPLX_NEUTRAL.npz, user-supplied, licensed by its owners): exact
    /// rest-pose offsets and the mean hand for .bvh/.glb/.json/.html. Without it, a skeleton of
    /// our own making with SMPL-X-like proportions.
    #[arg(long)]
    smplx_model: Option<PathBuf>,
    /// No progress bar (it is also off when stderr is not a terminal).
    #[arg(short, long)]
    quiet: bool,
}

#[derive(clap::Args, Debug)]
struct BatchArgs {
    /// A directory (every audio file in it: .wav .flac .mp3 .ogg .oga) or a text file listing
    /// one audio path per line (blank lines and lines starting with # are skipped; relative
    /// paths are relative to the list's folder).
    input: PathBuf,
    /// Folder for the outputs: OUT_DIR/<input stem>.<format>.
    #[arg(long)]
    out_dir: PathBuf,
    /// Output formats (extensions), comma-separated or repeated.
    #[arg(long, value_delimiter = ',', default_value = "npy")]
    format: Vec<String>,
    /// Regenerate outputs that already exist (default: skip an input whose outputs all exist).
    #[arg(long)]
    overwrite: bool,
    #[command(flatten)]
    common: CommonArgs,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum SamplerArg {
    Ddpm,
    Ddim,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum DeviceArg {
    Cpu,
    Gpu,
    Auto,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum DownmixArg {
    /// Average all channels.
    Average,
    /// Use channel 0 only (what SeamlessExpressive's front end does).
    Channel0,
}

impl From<DownmixArg> for Downmix {
    fn from(d: DownmixArg) -> Self {
        match d {
            DownmixArg::Average => Downmix::Average,
            DownmixArg::Channel0 => Downmix::Channel0,
        }
    }
}

fn main() -> ExitCode {
    quiet_headless_vulkan();
    let cli = Cli::parse();
    let common = match &cli.command {
        Command::Generate(g) => Some(&g.common),
        Command::Batch(b) => Some(&b.common),
        _ => None,
    };
    if let Some(g) = common
        && g.eta.is_some()
        && g.sampler != SamplerArg::Ddim
    {
        // A usage error (exit 2), like clap's own: η has no meaning for DDPM.
        Cli::command()
            .error(
                clap::error::ErrorKind::ArgumentConflict,
                "--eta applies to --sampler ddim only (DDPM's variance is fixed)",
            )
            .exit();
    }
    let level = match cli.verbose {
        0 => "warn",
        1 => "info",
        _ => "debug",
    };
    // symphonia logs every failed format probe at error level; our own error says it once.
    let filter = format!("{level},symphonia=off");
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or(filter))
        .format_timestamp(None)
        .init();
    progress::install_interrupt_handler();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            if is_broken_pipe(&e) {
                return ExitCode::SUCCESS;
            }
            if progress::interrupted() {
                eprintln!("s2m: interrupted: {}", one_line(&e));
                return ExitCode::from(130);
            }
            eprintln!("s2m: error: {}", one_line(&e));
            ExitCode::FAILURE
        }
    }
}

/// On a headless machine (no `XDG_RUNTIME_DIR`, no `WAYLAND_DISPLAY`), Mesa's implicit Vulkan
/// layer `VK_LAYER_MESA_device_select` tries to reach a Wayland compositor while enumerating
/// adapters, and libwayland prints "error: XDG_RUNTIME_DIR is invalid or not set" to stderr on a
/// run that succeeds. The layer only reorders adapters by the compositor's default, and we choose
/// adapters ourselves, so we switch it off (`NODEVICE_SELECT=1`) there, unless the user set it.
#[allow(unsafe_code)]
fn quiet_headless_vulkan() {
    let unset = |k: &str| std::env::var_os(k).is_none();
    if unset("XDG_RUNTIME_DIR") && unset("WAYLAND_DISPLAY") && unset("NODEVICE_SELECT") {
        // SAFETY: called first thing in `main`, before this process starts any thread (logging,
        // wgpu and the matmul thread pool all start later), so nothing reads or writes the
        // environment concurrently.
        unsafe { std::env::set_var("NODEVICE_SELECT", "1") };
    }
}

/// The cause chain on one line, joined by ": ", skipping a cause whose text the message
/// before it already contains (library errors often repeat their source in their own text).
pub(crate) fn one_line(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if !out.contains(&text) {
            if !out.is_empty() {
                out.push_str(": ");
            }
            out.push_str(&text);
        }
    }
    out.replace('\n', " ")
}

fn is_broken_pipe(e: &anyhow::Error) -> bool {
    e.chain()
        .filter_map(|c| c.downcast_ref::<std::io::Error>())
        .any(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
}

fn run(cli: Cli) -> Result<()> {
    // Refuse an output path that cannot receive the file before any work is done (the
    // writers check again at write time).
    let outputs: Vec<&PathBuf> = match &cli.command {
        Command::Generate(a) => a.output.iter().collect(),
        Command::Fbank { output, .. } | Command::Prosody { output, .. } => vec![output],
        Command::Batch(_) | Command::Info { .. } => vec![],
    };
    for o in outputs {
        check_output_path(o)?;
    }
    match cli.command {
        Command::Generate(args) => generate(args),
        Command::Batch(args) => batch::run(args),
        Command::Fbank { audio, output, downmix } => {
            let wave = s2m::core::audio::read_audio(&audio, downmix.into())?;
            // Read errors name the file already; the content checks after it do not.
            let feats = s2m::core::audio::fbank_from_waveform(&wave).with_context(|| audio.display().to_string())?;
            write_npy_atomic(&output, &feats)
        }
        Command::Prosody {
            audio,
            model,
            output,
            downmix,
        } => {
            let model = load_model(model.as_deref())?;
            // Audio the encoder would refuse is refused from the header, before decoding.
            let info = s2m::core::audio::probe_audio(&audio)?;
            if let Some(frames) = info.frames {
                let n16 = u128::from(frames) * u128::from(s2m::core::audio::SAMPLE_RATE) / u128::from(info.sample_rate);
                s2m::core::pipeline::check_encoder_length(u64::try_from(n16).unwrap_or(u64::MAX))
                    .with_context(|| audio.display().to_string())?;
            }
            let wave = s2m::core::audio::read_audio(&audio, downmix.into())?;
            // Read errors name the file already; the resampling and content checks do not.
            let e = s2m::core::audio::resample_to_16k(&wave)
                .and_then(|w| model.prosody(&w))
                .with_context(|| audio.display().to_string())?;
            write_npy_atomic(&output, &e)
        }
        Command::Info { model, json } => info(model.as_deref(), json),
    }
}

/// The model file at `path`, or the bundled demo model when none is given.
fn load_model(path: Option<&Path>) -> Result<Model> {
    match path {
        Some(p) => Ok(Model::load(p)?),
        None => s2m::bundled_model().context("no --model given"),
    }
}

/// Options, device and generator from the shared flags.
pub(crate) fn setup(c: &CommonArgs) -> Result<(Generator, GenerateOptions, Skeleton)> {
    let model = load_model(c.model.as_deref())?;
    let fps = f64::from(model.config.motion.fps);
    let to_frames = |secs: f64, what: &str| -> Result<usize> {
        if !(secs.is_finite() && secs > 0.0 && secs * fps < 1e9) {
            bail!("--{what} {secs} must be a positive number of seconds");
        }
        Ok((secs * fps).round() as usize)
    };
    let overlap = to_frames(c.overlap, "overlap")?;
    let crossfade = match c.crossfade {
        Some(secs) if secs.is_finite() && secs >= 0.0 && secs * fps < 1e9 => (secs * fps).round() as usize,
        Some(secs) => bail!("--crossfade {secs} must be a number of seconds, 0 or more"),
        None => WindowOptions::default_crossfade(overlap),
    };
    let window = WindowOptions {
        window: c.window.map(|w| to_frames(w, "window")).transpose()?,
        overlap,
        crossfade,
    };
    // Checked against each other (and the model's window) before any work; the library's
    // message names the frame counts, this line the flags they came from.
    window.resolve(&model).with_context(|| {
        let frames = |n: usize| format!("{n} frames");
        format!(
            "window settings at {fps} fps: --window {}, --overlap {} s ({}), --crossfade {} ({})",
            c.window
                .map_or("default (the model's)".to_string(), |w| format!("{w} s")),
            c.overlap,
            frames(overlap),
            c.crossfade.map_or("default".to_string(), |s| format!("{s} s")),
            frames(crossfade)
        )
    })?;
    let opts = GenerateOptions {
        sampler: match c.sampler {
            SamplerArg::Ddpm => SamplerKind::Ddpm,
            SamplerArg::Ddim => SamplerKind::Ddim {
                eta: c.eta.unwrap_or(0.0),
            },
        },
        steps: c.steps,
        guidance: c.guidance,
        seed: c.seed,
        num_samples: c.num_samples,
        downmix: c.downmix.into(),
        window,
        ..GenerateOptions::default()
    };
    // Checked before the device starts: a bad --steps should not wait for a GPU.
    model.schedule(&opts)?;
    let skeleton = match &c.smplx_model {
        Some(p) => Skeleton::from_smplx_model(p)?,
        None => Skeleton::default_smplx_like(),
    };
    let device = match c.device {
        DeviceArg::Cpu => Device::Cpu,
        DeviceArg::Gpu => Device::Gpu,
        DeviceArg::Auto => Device::Auto,
    };
    let generator = Generator::new(model, device)?;
    log::info!("sampling on {}", generator.backend_description());
    Ok((generator, opts, skeleton))
}

fn generate(a: GenerateArgs) -> Result<()> {
    let plan = outputs::Plan::new(&a.output, a.common.num_samples)?;
    let (mut generator, mut opts, skeleton) = setup(&a.common)?;
    if let Some(p) = &a.style {
        // The whole reference through the encoder (its errors name the file).
        let e = generator
            .model()
            .style_vector(&AudioInput::Path(p), opts.downmix)
            .context("cannot use the style reference (--style)")?;
        opts.prosody = Some(e);
    }
    if let Some(p) = &a.prosody {
        let e: Array1<f32> = read_npy(p)?
            .into_dimensionality::<Ix1>()
            .with_context(|| format!("{}: prosody must be a 1-D array", p.display()))?;
        opts.prosody = Some(e);
    }
    if let Some(p) = &a.noise {
        let (x_t, z) = split_noise(read_npy(p)?).with_context(|| p.display().to_string())?;
        if a.common.num_samples != 1 {
            bail!("{}: --noise holds one sample's noise; use --num-samples 1", p.display());
        }
        opts.noise_x_t = Some(x_t);
        opts.noise_z = z;
    }
    let audio_16k = plan.html_audio(&a.audio, opts.downmix)?;
    if a.live {
        if a.common.steps.is_none() && matches!(opts.sampler, SamplerKind::Ddim { .. }) {
            opts.steps = Some(LIVE_STEPS);
        }
        let motion = live_generate(&mut generator, &a.audio, &opts)?;
        return plan.write(&motion, &a.audio, audio_16k.as_deref(), &skeleton);
    }
    let bar = progress::Bar::new(a.common.quiet, &a.audio);
    opts.observer = bar.observer();
    let motion = generator.generate(&outputs::input(&a.audio, audio_16k.as_deref()), &opts);
    bar.finish();
    let motion = motion?;
    plan.write(&motion, &a.audio, audio_16k.as_deref(), &skeleton)
}

/// DDIM steps of `generate --live` unless --steps says (BENCHMARKS.md "Live mode").
const LIVE_STEPS: usize = 10;

/// The file through a live stream in 40 ms chunks (decoded as a stream, any length).
fn live_generate(generator: &mut Generator, audio: &Path, opts: &GenerateOptions) -> Result<Motion> {
    use s2m::core::audio::{SAMPLE_RATE, Stream16k};
    let mut source = Stream16k::open(audio, opts.downmix)?;
    let live = s2m::LiveOptions::for_model(generator.model());
    let mut stream = generator.live(opts, live, SAMPLE_RATE)?;
    stream.record_windows();
    let (mut chunks, mut buf) = (Vec::new(), Vec::new());
    loop {
        buf.clear();
        if source.next_chunk(&mut buf, 640)? == 0 {
            break;
        }
        chunks.extend(stream.push(&buf).with_context(|| audio.display().to_string())?);
        if progress::interrupted() {
            bail!("interrupted");
        }
    }
    let (tail, windows) = stream
        .finish_with_windows()
        .with_context(|| audio.display().to_string())?;
    chunks.extend(tail);
    let model = generator.model();
    let prosody = windows
        .first()
        .map(|w| w.prosody.clone())
        .ok_or_else(|| anyhow::anyhow!("{}: no motion frame (audio too short)", audio.display()))?;
    Ok(Motion {
        data: s2m::core::windowed::collect(&chunks, opts.num_samples, model.config.motion.dim),
        fps: model.config.motion.fps,
        smplx_joints: model.config.motion.smplx_joints.clone(),
        joint_names: model.config.motion.joint_names.clone(),
        prosody,
        windows,
    })
}

/// `[N, 129]` → x_T only; `[K+1, N, 129]` → x_T and K step draws. Both become batch 1.
fn split_noise(arr: ArrayD<f32>) -> Result<(Array3<f32>, Option<Array4<f32>>)> {
    match arr.ndim() {
        2 => Ok((arr.insert_axis(Axis(0)).into_dimensionality()?, None)),
        3 => {
            let k1 = arr.shape()[0];
            if k1 < 2 {
                bail!("noise [K+1, frames, 129] needs K >= 1, got shape {:?}", arr.shape());
            }
            let x_t = arr.index_axis(Axis(0), 0).to_owned().insert_axis(Axis(0));
            let z = arr.slice_axis(Axis(0), (1..).into()).to_owned().insert_axis(Axis(0));
            Ok((x_t.into_dimensionality()?, Some(z.into_dimensionality()?)))
        }
        n => bail!(
            "noise must be [frames, 129] or [K+1, frames, 129], got {n} dimensions {:?}",
            arr.shape()
        ),
    }
}

/// Read a float32 .npy file (`--noise`, `--prosody`): at most
/// [`s2m::core::export::npy::MAX_NPY_BYTES`], its header checked against its size before the
/// array is allocated (`s2m::core::export::npy::read_f32`).
fn read_npy(path: &Path) -> Result<ArrayD<f32>> {
    let f = File::open(path).with_context(|| format!("{}: cannot open", path.display()))?;
    let len = f
        .metadata()
        .with_context(|| format!("{}: cannot open", path.display()))?
        .len();
    let max = s2m::core::export::npy::MAX_NPY_BYTES as u64;
    if len > max {
        bail!(
            "{}: {len} bytes is larger than the {max} bytes accepted for a .npy input",
            path.display()
        );
    }
    let mut bytes = Vec::with_capacity(len as usize);
    BufReader::new(f)
        .read_to_end(&mut bytes)
        .with_context(|| format!("{}: read failed", path.display()))?;
    Ok(s2m::core::export::npy::read_f32(&bytes, &path.display().to_string())?)
}

/// Refuse an output path that cannot receive a file before doing any work: a directory (or a
/// path ending in `/`), or an existing non-regular file (a device or FIFO would be replaced by
/// the rename, not written to).
pub(crate) fn check_output_path(path: &Path) -> Result<()> {
    if path.file_name().is_none() || path.as_os_str().to_string_lossy().ends_with('/') {
        bail!("{}: output must be a file path, not a directory", path.display());
    }
    if let Ok(meta) = std::fs::metadata(path) {
        if meta.is_dir() {
            bail!("{}: output is an existing directory", path.display());
        }
        if !meta.is_file() {
            bail!(
                "{}: output exists and is not a regular file (outputs are written to a temporary file and renamed)",
                path.display()
            );
        }
    }
    Ok(())
}

/// Write an f32 array of any shape as .npy through the library's one atomic writer,
/// [`s2m::core::export::write_atomic`] (a fresh temporary file beside `path`, flushed and
/// synced, renamed into place, the directory synced; on any failure, a panic included, the
/// temporary file is removed and a file already at `path` is left as it was): whole or not at
/// all. The output's directory is created first.
pub(crate) fn write_npy_atomic<A, D>(path: &Path, arr: &ndarray::ArrayBase<A, D>) -> Result<()>
where
    A: ndarray::Data<Elem = f32>,
    D: ndarray::Dimension,
{
    check_output_path(path)?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create the output directory", dir.display()))?;
    s2m::core::export::write_atomic(path, |w| {
        arr.write_npy(w).map_err(|e| match e {
            ndarray_npy::WriteNpyError::Io(source) => s2m::core::Error::Io {
                path: path.to_owned(),
                source,
            },
            other => s2m::core::Error::InvalidArgument(format!("{}: cannot encode as .npy: {other}", path.display())),
        })
    })?;
    Ok(())
}

/// `s2m info`: everything goes to standard output through one locked handle. A write error
/// is returned (with the `io::Error` in its chain): `main` exits quietly with 0 on a closed pipe
/// (`s2m info | head -1`) and reports anything else (ENOSPC on /dev/full) as a one-line error.
fn info(path: Option<&Path>, json: bool) -> Result<()> {
    let model = load_model(path)?;
    let text = if json {
        Some(serde_json::to_string_pretty(&model.config)?)
    } else {
        None
    };
    let mut out = std::io::stdout().lock();
    write_info(&model, text.as_deref(), &mut out)
        .and_then(|()| out.flush())
        .context("cannot write to standard output")
}

/// The `info` text (or `json`, when given) of `model`, written to `out`.
fn write_info(model: &Model, json: Option<&str>, out: &mut impl Write) -> std::io::Result<()> {
    if let Some(json) = json {
        return writeln!(out, "{json}");
    }
    let c = &model.config;
    let d = &c.denoiser;
    let e = &c.prosody_encoder;
    writeln!(out, "file:        {}", model.path.display())?;
    writeln!(out, "preset:      {}", c.preset)?;
    writeln!(out, "parameters:  {}", model.n_params)?;
    let attention = match d.attn_window {
        0 => String::new(),
        w => format!(" attention=±{w} frames"),
    };
    writeln!(
        out,
        "denoiser:    MDM d={} heads={} layers={} ff={} prosody_dim={}{attention}",
        d.latent_dim, d.num_heads, d.num_layers, d.ff_size, d.prosody_dim
    )?;
    let condition = match d.frame_features.as_str() {
        "" => "global prosody vector only".to_string(),
        kind => format!(
            "global prosody vector + frame features {kind} ({} values/frame)",
            d.frame_dim
        ),
    };
    writeln!(out, "condition:   {condition}")?;
    writeln!(
        out,
        "encoder:     ECAPA-TDNN channels={:?} kernels={:?} dilations={:?} embed={}",
        e.channels, e.kernel_sizes, e.dilations, e.embed_dim
    )?;
    writeln!(
        out,
        "diffusion:   {} steps, {} schedule, predicts {}, guidance {}",
        c.diffusion.steps, c.diffusion.noise_schedule, c.diffusion.predict, c.diffusion.guidance_scale
    )?;
    writeln!(
        out,
        "motion:      {} values/frame at {} fps, at most {} frames ({:.1} s)",
        c.motion.dim,
        c.motion.fps,
        c.motion.max_frames,
        c.motion.max_frames as f64 / c.motion.fps as f64
    )?;
    let p = &c.provenance;
    writeln!(out, "data:        {}", p.data)?;
    if !p.metrics.is_empty() {
        writeln!(out, "metrics:     {}", p.metrics)?;
    }
    writeln!(out, "licence:     {}", p.licence)?;
    writeln!(out, "date:        {}", p.date)?;
    writeln!(out, "command:     {}", p.command)?;
    if !p.commit.is_empty() {
        writeln!(out, "commit:      {}", p.commit)?;
    }
    Ok(())
}
