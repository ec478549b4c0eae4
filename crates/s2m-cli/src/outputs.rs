//! `-o` outputs: the format of each path by its extension, several per run, K files per
//! format for `--num-samples K` (except `.npy`, which holds all K). Every file is written to a
//! temporary file and renamed, so a failed run leaves no partial output and an existing file
//! is replaced only by a whole new one.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use ndarray::Axis;
use s2m::core::audio::Downmix;
use s2m::core::export::{self, Format, Skeleton};
use s2m::core::pipeline::{AudioInput, Motion};

/// Longest audio an `.html` preview embeds (its WAV is base64 in the page): 30 minutes.
const MAX_HTML_SECONDS: f64 = 1800.0;

/// What a run writes.
#[derive(Debug)]
pub struct Plan {
    outputs: Vec<(PathBuf, Kind)>,
    num_samples: usize,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Npy,
    Html,
    Other(Format),
}

impl Plan {
    /// Check every path's extension and writability before any work.
    pub fn new(paths: &[PathBuf], num_samples: usize) -> Result<Self> {
        let mut outputs = Vec::new();
        for p in paths {
            let kind = kind_of(p)?;
            outputs.push((p.clone(), kind));
            for target in targets(p, kind, num_samples) {
                crate::check_output_path(&target)?;
            }
        }
        Ok(Self { outputs, num_samples })
    }

    /// Every file this plan writes.
    pub fn files(&self) -> Vec<PathBuf> {
        self.outputs
            .iter()
            .flat_map(|(p, k)| targets(p, *k, self.num_samples))
            .collect()
    }

    /// The 16 kHz audio an `.html` output embeds, or `None` when the plan has none. The length
    /// limit is checked from the file's header before anything is decoded (and once more on
    /// the decoded samples, for an MP3 whose header only estimates it); the file is then
    /// decoded once, and the same samples feed the generator ([`input`]) and the page.
    pub fn html_audio(&self, audio: &Path, downmix: Downmix) -> Result<Option<Vec<f32>>> {
        let Some((html, _)) = self.outputs.iter().find(|(_, k)| *k == Kind::Html) else {
            return Ok(None);
        };
        let too_long = |secs: f64| -> Result<()> {
            if secs > MAX_HTML_SECONDS {
                bail!(
                    "{}: an .html preview embeds its audio; {secs:.0} s is over the {MAX_HTML_SECONDS:.0} s limit (write .glb or .bvh instead)",
                    html.display()
                );
            }
            Ok(())
        };
        let info = s2m::core::audio::probe_audio(audio)?;
        if let Some(frames) = info.frames {
            too_long(frames as f64 / f64::from(info.sample_rate))?;
        }
        let a = s2m::core::pipeline::load_16k(&AudioInput::Path(audio), downmix)?;
        too_long(a.len() as f64 / f64::from(s2m::core::audio::SAMPLE_RATE))?;
        Ok(Some(a))
    }

    /// Write every output of `motion`, generated from `audio` (the preview's title); `audio_16k`
    /// is [`Plan::html_audio`]'s result.
    pub fn write(&self, motion: &Motion, audio: &Path, audio_16k: Option<&[f32]>, skeleton: &Skeleton) -> Result<()> {
        for (path, kind) in &self.outputs {
            match kind {
                Kind::Npy if self.num_samples == 1 => {
                    crate::write_npy_atomic(path, &motion.data.index_axis(Axis(0), 0))?
                }
                Kind::Npy => crate::write_npy_atomic(path, &motion.data)?,
                Kind::Other(format) => {
                    for (k, target) in targets(path, *kind, self.num_samples).iter().enumerate() {
                        export::write(
                            target,
                            *format,
                            motion.data.index_axis(Axis(0), k),
                            motion.fps,
                            skeleton,
                        )
                        .with_context(|| target.display().to_string())?;
                    }
                }
                Kind::Html => {
                    let Some(a) = audio_16k else {
                        bail!(
                            "{}: internal error: the preview's audio was not decoded",
                            path.display()
                        );
                    };
                    let title = audio
                        .file_name()
                        .map(|n| n.to_string_lossy().into_owned())
                        .unwrap_or_else(|| "s2m".into());
                    for (k, target) in targets(path, *kind, self.num_samples).iter().enumerate() {
                        let json =
                            export::json::to_json_string(motion.data.index_axis(Axis(0), k), motion.fps, skeleton)?;
                        export::write_atomic(target, |w| export::html::write_html_page(w, &json, a, &title))
                            .with_context(|| target.display().to_string())?;
                    }
                }
            }
        }
        Ok(())
    }
}

/// What the generator reads: the samples [`Plan::html_audio`] decoded, else the file itself
/// (decoded as a stream when long).
pub fn input<'a>(audio: &'a Path, audio_16k: Option<&'a [f32]>) -> AudioInput<'a> {
    match audio_16k {
        Some(samples) => AudioInput::Samples {
            samples,
            sample_rate: s2m::core::audio::SAMPLE_RATE,
        },
        None => AudioInput::Path(audio),
    }
}

fn kind_of(p: &Path) -> Result<Kind> {
    let ext = p
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    Ok(match ext.as_str() {
        "npy" => Kind::Npy,
        "html" | "htm" => Kind::Html,
        _ => Kind::Other(Format::from_path(p).map_err(|_| {
            anyhow::anyhow!(
                "{}: unknown output format `.{ext}` (extensions: .npy .npz .bvh .glb .json .html)",
                p.display()
            )
        })?),
    })
}

/// The files one `-o` path stands for: itself, or NAME-k.EXT for K > 1 samples (not .npy).
fn targets(p: &Path, kind: Kind, num_samples: usize) -> Vec<PathBuf> {
    if num_samples == 1 || kind == Kind::Npy {
        return vec![p.to_path_buf()];
    }
    let stem = p
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = p
        .extension()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    (0..num_samples)
        .map(|k| p.with_file_name(format!("{stem}-{k}.{ext}")))
        .collect()
}
