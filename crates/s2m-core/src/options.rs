//! What a generation call is asked to do: [`GenerateOptions`] (sampler, steps, guidance, seed,
//! batch, prosody override, windows, observer), [`WindowOptions`] (how long audio is cut),
//! [`Progress`] / [`ProgressObserver`], and the checks every generation makes before it touches
//! audio. Above the model (`model.rs`: [`Model::schedule`] is defined here, beside the options
//! it reads), below generation: [`crate::pipeline`] re-exports the generation options,
//! [`crate::windowed`] the window options and progress.

use std::ops::ControlFlow;
use std::sync::Arc;

use ndarray::{Array1, Array3, Array4};

use crate::audio::Downmix;
use crate::diffusion::respace::Spacing;
use crate::diffusion::{SamplerKind, SpacedSchedule};
use crate::error::{Error, Result};
use crate::model::Model;

/// DDIM step count when none is given: 20, chosen by measurement on the bundled model (README
/// "Choosing the sampler": of the samplers within 2× the real motion's jitter, the one that
/// meets the most of the training issue's bars; DDIM-10 moves a calm voice's body faster than
/// any real clip, DDIM-50 and DDPM-1000 leave its hands slower than any).
pub const DEFAULT_DDIM_STEPS: usize = 20;

/// Most motion samples one [`generate`](crate::pipeline::generate) call draws (the batch is
/// held in memory at once, twice for classifier-free guidance); more is an
/// [`Error::InvalidArgument`] before anything is allocated. Draw larger sets in several calls
/// with different seeds.
pub const MAX_NUM_SAMPLES: usize = 256;

/// Options of one generation call. `Default` gives DDIM (η = 0) with [`DEFAULT_DDIM_STEPS`]
/// steps, the model's guidance, seed 0, one sample, default windows. The paper's sampler is
/// `sampler: SamplerKind::Ddpm, steps: None` (all T steps, 20× the denoiser passes).
#[derive(Clone, Debug)]
pub struct GenerateOptions {
    /// DDPM (fixed small variance) or DDIM with η.
    pub sampler: SamplerKind,
    /// Kept diffusion steps K: DDPM respaces by one section of K (`None` = all T); DDIM uses
    /// `"ddimK"` (`None` = [`DEFAULT_DDIM_STEPS`]), falling back to the section rule when no
    /// stride gives K.
    pub steps: Option<usize>,
    /// Classifier-free guidance scale (`None` = the model's default, 2.5); 1 skips the
    /// unconditional pass.
    pub guidance: Option<f32>,
    /// Seed of the portable noise generator; sample b uses stream `seed + b`.
    pub seed: u64,
    /// Number of motion samples for the same audio.
    pub num_samples: usize,
    /// Injected noise: x_T `[B, N, 129]` and optionally every step's z `[B, K, N, 129]`.
    /// Parts not given are drawn from `seed`.
    pub noise_x_t: Option<Array3<f32>>,
    pub noise_z: Option<Array4<f32>>,
    /// Use this prosody vector `[E]` instead of the encoder's on the audio (every window): e.g.
    /// the style of a reference recording, [`Model::style_vector`]. For a model with frame
    /// features it replaces only the prosody vector; the frame features (the timing) still come
    /// from the speech.
    pub prosody: Option<Array1<f32>>,
    /// How multi-channel audio becomes mono.
    pub downmix: Downmix,
    /// How audio longer than one window is cut (window, overlap, crossfade).
    pub window: WindowOptions,
    /// Told after every diffusion step (of every window); can cancel.
    pub observer: Option<Arc<dyn ProgressObserver>>,
}

impl Default for GenerateOptions {
    fn default() -> Self {
        Self {
            sampler: SamplerKind::Ddim { eta: 0.0 },
            steps: None,
            guidance: None,
            seed: 0,
            num_samples: 1,
            noise_x_t: None,
            noise_z: None,
            prosody: None,
            downmix: Downmix::Average,
            window: WindowOptions::default(),
            observer: None,
        }
    }
}

impl Model {
    /// Build the respaced schedule for these options (see [`GenerateOptions::steps`]): the
    /// cosine schedule of the config's `diffusion.steps` (T), `cosine_s` and `max_beta`. More
    /// steps than T is an [`Error::InvalidArgument`] naming the limit, before any allocation.
    pub fn schedule(&self, opts: &GenerateOptions) -> Result<SpacedSchedule> {
        let d = &self.config.diffusion;
        let t = d.steps;
        if let Some(k) = opts.steps
            && k > t
        {
            return Err(Error::InvalidArgument(format!(
                "steps = {k} exceeds the model's {t} diffusion steps (diffusion.steps); use at most {t}"
            )));
        }
        let spacing = match (opts.sampler, opts.steps) {
            (SamplerKind::Ddpm, None) => Spacing::Sections(vec![t]),
            (SamplerKind::Ddpm, Some(k)) => Spacing::Sections(vec![k]),
            (SamplerKind::Ddim { .. }, k) => Spacing::Ddim(k.unwrap_or(DEFAULT_DDIM_STEPS)),
        };
        SpacedSchedule::cosine(t, d.cosine_s, d.max_beta, &spacing)
    }
}

/// Default overlap between windows, frames (1 s at 30 fps).
pub const DEFAULT_OVERLAP: usize = 30;
/// Default crossfade at each seam, frames (0.5 s at 30 fps; within the overlap).
pub const DEFAULT_CROSSFADE: usize = 15;

/// How long audio is cut into windows ([`crate::windowed`]): W frames per window, each sharing
/// its first O frames with the previous window; of those, the first O − C are inpainted and
/// the last C crossfaded. `Default`: windows of the model's `max_frames`, an overlap of
/// [`DEFAULT_OVERLAP`] (30) frames, a crossfade of [`DEFAULT_CROSSFADE`] (15).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WindowOptions {
    /// Frames per window W (`None`: the model's `motion.max_frames`).
    pub window: Option<usize>,
    /// Frames O each window shares with the previous one (1 ≤ O < W).
    pub overlap: usize,
    /// Frames C of linear crossfade at the end of each shared stretch (C < O, so at least one
    /// shared frame is inpainted; 0: no crossfade).
    pub crossfade: usize,
}

impl Default for WindowOptions {
    fn default() -> Self {
        Self {
            window: None,
            overlap: DEFAULT_OVERLAP,
            crossfade: DEFAULT_CROSSFADE,
        }
    }
}

impl WindowOptions {
    /// (W, O, C) for `model`, checked against each other: 2 ≤ W ≤ max_frames, 1 ≤ O < W,
    /// C < O. A violation is an [`Error::InvalidArgument`] naming both values it compares.
    pub fn resolve(&self, model: &Model) -> Result<(usize, usize, usize)> {
        let max = model.config.motion.max_frames;
        let w = self.window.unwrap_or(max);
        let (o, c) = (self.overlap, self.crossfade);
        if !(2..=max).contains(&w) {
            return Err(Error::InvalidArgument(format!(
                "window = {w} frames must be in 2..={max} (the model's max_frames)"
            )));
        }
        if o == 0 || o >= w {
            return Err(Error::InvalidArgument(format!(
                "overlap = {o} frames must be at least 1 and less than the window ({w} frames)"
            )));
        }
        if c >= o {
            return Err(Error::InvalidArgument(format!(
                "crossfade = {c} frames must be less than the overlap ({o} frames): the first \
                 overlap - crossfade shared frames are inpainted, at least one"
            )));
        }
        Ok((w, o, c))
    }

    /// The crossfade to use with an overlap of `overlap` frames when none is chosen: the
    /// default ([`DEFAULT_CROSSFADE`]) or half the overlap, whichever is shorter (the default
    /// overlap keeps the default crossfade; a shorter one inpaints at least half its frames).
    pub fn default_crossfade(overlap: usize) -> usize {
        DEFAULT_CROSSFADE.min(overlap / 2)
    }

    /// Number of windows for `frames` motion frames: 1 if they fit one window, else
    /// `1 + ceil((N - W) / (W - O))`.
    pub fn count(w: usize, o: usize, frames: usize) -> usize {
        if frames <= w {
            1
        } else {
            1 + (frames - w).div_ceil(w - o)
        }
    }
}

/// Where a generation is: window `window` (0-based) of `windows` (when the length is known),
/// step `step` of `steps` within it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Progress {
    pub window: usize,
    pub windows: Option<usize>,
    pub step: usize,
    pub steps: usize,
}

/// Told after every diffusion step of every window; `ControlFlow::Break(())` cancels the
/// generation ([`Error::Cancelled`]; nothing more is emitted).
pub trait ProgressObserver: Send + Sync {
    fn progress(&self, p: &Progress) -> ControlFlow<()>;
}

impl<F: Fn(&Progress) -> ControlFlow<()> + Send + Sync> ProgressObserver for F {
    fn progress(&self, p: &Progress) -> ControlFlow<()> {
        self(p)
    }
}

impl std::fmt::Debug for dyn ProgressObserver + '_ {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ProgressObserver")
    }
}

/// The checks every generation makes before touching audio, in one place
/// ([`crate::pipeline::generate`] and [`crate::windowed::Streamer::new`]): `num_samples` in
/// `1..=MAX_NUM_SAMPLES`, the step count (the schedule is built), the window settings, a
/// caller-supplied prosody vector. Returns the schedule and the resolved (window, overlap,
/// crossfade).
pub(crate) fn check_options(model: &Model, opts: &GenerateOptions) -> Result<(SpacedSchedule, (usize, usize, usize))> {
    if opts.num_samples == 0 || opts.num_samples > MAX_NUM_SAMPLES {
        return Err(Error::InvalidArgument(format!(
            "num_samples = {} must be in 1..={MAX_NUM_SAMPLES}",
            opts.num_samples
        )));
    }
    let schedule = model.schedule(opts)?;
    let window = opts.window.resolve(model)?;
    if let Some(e) = &opts.prosody {
        check_prosody(model, e)?;
    }
    Ok((schedule, window))
}

/// A caller-supplied prosody vector must have the model's length and be finite.
fn check_prosody(model: &Model, e: &Array1<f32>) -> Result<()> {
    let want = model.config.denoiser.prosody_dim;
    if e.len() != want {
        return Err(Error::InvalidArgument(format!(
            "prosody vector has {} values, the model wants {want}",
            e.len()
        )));
    }
    if e.iter().any(|v| !v.is_finite()) {
        return Err(Error::NonFinite("prosody vector".into()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::fixtures_dir;

    #[test]
    fn steps_beyond_the_models_t_are_refused_naming_the_limit() {
        let model = Model::load(fixtures_dir().join("model_tiny.safetensors")).expect("load");
        let t = model.config.diffusion.steps;
        for sampler in [SamplerKind::Ddpm, SamplerKind::Ddim { eta: 0.0 }] {
            for k in [t + 1, 2_000_000_000_000, usize::MAX] {
                let opts = GenerateOptions {
                    sampler,
                    steps: Some(k),
                    ..GenerateOptions::default()
                };
                let e = model.schedule(&opts).expect_err("must fail");
                assert!(matches!(e, Error::InvalidArgument(_)), "{e}");
                assert!(e.to_string().contains(&format!("at most {t}")), "{e}");
            }
        }
    }

    #[test]
    fn window_settings_are_checked_against_each_other_naming_both() {
        let model = Model::load(fixtures_dir().join("model_tiny.safetensors")).expect("load");
        let max = model.config.motion.max_frames;
        let opts = |window, overlap, crossfade| WindowOptions {
            window,
            overlap,
            crossfade,
        };
        assert_eq!(
            WindowOptions::default().resolve(&model).expect("default"),
            (max, DEFAULT_OVERLAP, DEFAULT_CROSSFADE)
        );
        assert_eq!(opts(Some(20), 6, 0).resolve(&model).expect("no crossfade"), (20, 6, 0));
        assert_eq!(
            opts(Some(20), 6, 5).resolve(&model).expect("one pinned frame"),
            (20, 6, 5)
        );
        for (o, needles) in [
            (
                opts(Some(max + 1), 6, 3),
                vec![format!("window = {}", max + 1), format!("2..={max}")],
            ),
            (opts(Some(1), 0, 0), vec!["window = 1".into()]),
            (opts(Some(20), 0, 0), vec!["overlap = 0".into()]),
            (
                opts(Some(20), 20, 3),
                vec!["overlap = 20".into(), "window (20 frames)".into()],
            ),
            (
                opts(None, 10, 10),
                vec!["crossfade = 10".into(), "overlap (10 frames)".into()],
            ),
            (
                opts(None, 10, 11),
                vec!["crossfade = 11".into(), "overlap (10 frames)".into()],
            ),
        ] {
            let e = o.resolve(&model).expect_err("must fail");
            assert!(matches!(e, Error::InvalidArgument(_)), "{o:?}: {e}");
            for n in needles {
                assert!(e.to_string().contains(&n), "{o:?}: {e} lacks {n:?}");
            }
        }
    }

    #[test]
    fn the_default_crossfade_is_the_librarys_or_half_a_shorter_overlap() {
        assert_eq!(WindowOptions::default_crossfade(DEFAULT_OVERLAP), DEFAULT_CROSSFADE);
        assert_eq!(WindowOptions::default_crossfade(60), DEFAULT_CROSSFADE);
        assert_eq!(WindowOptions::default_crossfade(15), 7);
        assert_eq!(WindowOptions::default_crossfade(1), 0);
        for o in 1..100 {
            assert!(WindowOptions::default_crossfade(o) < o, "overlap {o}");
        }
    }
}
