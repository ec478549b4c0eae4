//! `s2m batch`: one generator, many inputs. An input whose outputs all exist is skipped (so an
//! interrupted batch resumes where it stopped); a bad input is reported and the batch carries
//! on; the failures are listed at the end and make the exit status 1.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use crate::outputs::Plan;
use crate::{BatchArgs, setup};

/// Extensions a folder scan picks up.
const AUDIO_EXTENSIONS: [&str; 5] = ["wav", "flac", "mp3", "ogg", "oga"];

pub fn run(a: BatchArgs) -> Result<()> {
    let inputs = list_inputs(&a.input)?;
    if inputs.is_empty() {
        bail!("{}: no audio files to process", a.input.display());
    }
    std::fs::create_dir_all(&a.out_dir).with_context(|| format!("{}: cannot create", a.out_dir.display()))?;
    let (mut generator, mut opts, skeleton) = setup(&a.common)?;
    let mut failures: Vec<(PathBuf, String)> = Vec::new();
    let (mut done, mut skipped) = (0usize, 0usize);
    let mut seen = std::collections::HashMap::<String, PathBuf>::new();
    for input in &inputs {
        let stem = input
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        if let Some(first) = seen.insert(stem.clone(), input.clone()) {
            failures.push((
                input.clone(),
                format!("its outputs would overwrite those of {} (same name)", first.display()),
            ));
            continue;
        }
        let paths: Vec<PathBuf> = a.format.iter().map(|f| a.out_dir.join(format!("{stem}.{f}"))).collect();
        let result = (|| -> Result<bool> {
            let plan = Plan::new(&paths, a.common.num_samples)?;
            if !a.overwrite && plan.files().iter().all(|p| p.is_file()) {
                return Ok(false);
            }
            let bar = crate::progress::Bar::new(a.common.quiet, input);
            opts.observer = bar.observer();
            let audio_16k = plan.html_audio(input, opts.downmix)?;
            let motion = generator.generate(&crate::outputs::input(input, audio_16k.as_deref()), &opts);
            bar.finish();
            plan.write(&motion?, input, audio_16k.as_deref(), &skeleton)?;
            Ok(true)
        })();
        match result {
            Ok(true) => {
                done += 1;
                if !a.common.quiet {
                    eprintln!("s2m: {} -> {}", input.display(), a.out_dir.join(&stem).display());
                }
            }
            Ok(false) => skipped += 1,
            Err(e) if crate::progress::interrupted() => {
                eprintln!(
                    "s2m batch: interrupted at {} ({done} generated, {skipped} skipped); run the same command to resume",
                    input.display()
                );
                return Err(e);
            }
            Err(e) => {
                let msg = crate::one_line(&e);
                if !a.common.quiet {
                    eprintln!("s2m: failed: {}: {msg}", input.display());
                }
                failures.push((input.clone(), msg));
            }
        }
    }
    eprintln!(
        "s2m batch: {done} generated, {skipped} skipped (outputs exist), {} failed",
        failures.len()
    );
    if failures.is_empty() {
        return Ok(());
    }
    let list: Vec<String> = failures
        .iter()
        .map(|(p, m)| format!("  {}: {m}", p.display()))
        .collect();
    bail!(
        "{} of {} inputs failed:\n{}",
        failures.len(),
        inputs.len(),
        list.join("\n")
    )
}

/// The inputs: a folder's audio files (sorted), or a list file's lines.
fn list_inputs(input: &Path) -> Result<Vec<PathBuf>> {
    if input.is_dir() {
        let mut out = Vec::new();
        for entry in std::fs::read_dir(input).with_context(|| format!("{}: cannot list", input.display()))? {
            let p = entry?.path();
            let ext = p
                .extension()
                .map(|e| e.to_string_lossy().to_ascii_lowercase())
                .unwrap_or_default();
            if p.is_file() && AUDIO_EXTENSIONS.contains(&ext.as_str()) {
                out.push(p);
            }
        }
        out.sort();
        return Ok(out);
    }
    let text = std::fs::read_to_string(input).with_context(|| format!("{}: cannot read the list", input.display()))?;
    let base = input.parent().unwrap_or(Path::new("."));
    Ok(text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| {
            let p = PathBuf::from(l);
            if p.is_absolute() { p } else { base.join(p) }
        })
        .collect())
}
