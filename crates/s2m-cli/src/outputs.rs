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

    /// Write every output of `motion` (generated from `audio`).
    pub fn write(&self, motion: &Motion, audio: &Path, skeleton: &Skeleton, downmix: Downmix) -> Result<()> {
        let mut audio_16k: Option<Vec<f32>> = None;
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
                    if audio_16k.is_none() {
                        let a = s2m::core::pipeline::load_16k(&AudioInput::Path(audio), downmix)?;
                        let secs = a.len() as f64 / f64::from(s2m::core::audio::SAMPLE_RATE);
                        if secs > MAX_HTML_SECONDS {
                            bail!(
                                "{}: an .html preview embeds its audio; {secs:.0} s is over the {MAX_HTML_SECONDS:.0} s limit (write .glb or .bvh instead)",
                                path.display()
                            );
                        }
                        audio_16k = Some(a);
                    }
                    let a = audio_16k.as_deref().unwrap_or_default();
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
