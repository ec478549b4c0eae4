//! The hostile-input corpus (`tests/corpus/`): every row of `tests/corpus/expected.tsv` run
//! through the real `s2m` binary, and every input through the library under `catch_unwind`.
//!
//! The inputs are made in a temporary directory by `tests/corpus/generate.rs` (included below);
//! rows marked `slow` (the real 1-hour WAV) run only with `--ignored`:
//!
//! ```sh
//! cargo test -p s2m-cli --test corpus                 # every row but the slow ones
//! cargo test -p s2m-cli --test corpus -- --ignored    # the slow rows (the 1-hour file)
//! ```
//!
//! What every run must do (`universal`), whatever its row says: exit 0 or 1 — never a signal,
//! never 101 (a panic) — with no panic text on stderr; success leaves stderr empty; failure
//! writes one line starting `s2m: error:`, creates no fresh `-o` path, leaves an existing one
//! byte-identical and leaves no temporary file. What the row says (`expectation`): `ok` with a
//! sane output (frame count, columns, finite values), or `error` naming the input file (the
//! model file in model rows) with the row's fragment. A row whose `run` is `bug` states the
//! right outcome for a known bug: it must still miss it (else the test asks to promote it),
//! and the universal rules still hold.

#[path = "../../../tests/corpus/generate.rs"]
mod generate;

use std::collections::{BTreeMap, BTreeSet};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Instant;

use ndarray::ArrayD;
use ndarray_npy::ReadNpyExt;
use s2m::core::audio::Downmix;
use s2m::core::pipeline::{AudioInput, Model, load_16k};
use s2m::core::testing::fixtures_dir;

/// Options of every `generate` row before the row's own `args`: one DDIM step on the CPU.
const QUICK: &[&str] = &["--device", "cpu", "--sampler", "ddim", "--steps", "1", "--quiet"];

/// What an existing output file holds before a failing run (it must hold it after).
const PRECIOUS: &[u8] = b"an existing output file that a failed run must leave alone\n";

fn table_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/corpus/expected.tsv")
}

#[derive(Debug, Clone, PartialEq)]
enum Expect {
    /// Success; the output's length is that of `secs` seconds, give or take `slack` frames.
    Ok { secs: f64, slack: usize },
    /// Failure; stderr contains this fragment.
    Error(String),
}

/// One row of the table.
#[derive(Debug, Clone)]
struct Case {
    line: usize,
    case: String,
    command: String,
    /// Input file names (from `generate::INPUTS`); `None` for `-`.
    audio: Option<String>,
    /// `tiny` (the fixture model), a generated model file name, or `None`.
    model: Option<String>,
    args: Vec<String>,
    slow: bool,
    /// A known bug: the row states the right outcome, the code does not give it yet. The
    /// universal rules still hold; the expectation must still fail (else the row is fixed).
    bug: bool,
    expect: Expect,
}

impl Case {
    /// The file a failure must name: the model in model rows, else the audio.
    fn named_file(&self) -> &str {
        match (&self.model, &self.audio) {
            (Some(m), _) if m != "tiny" => m,
            (_, Some(a)) => a,
            (Some(m), None) => m,
            (None, None) => unreachable!("row without a file"),
        }
    }
}

fn parse_table() -> Vec<Case> {
    let text = std::fs::read_to_string(table_path()).expect("read tests/corpus/expected.tsv");
    let mut rows = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#'));
    let (_, header) = rows.next().expect("table header");
    let cols: Vec<&str> = header.split('\t').collect();
    assert_eq!(
        cols,
        [
            "case", "command", "audio", "model", "args", "run", "expect", "detail", "what", "current"
        ],
        "expected.tsv columns"
    );
    let mut seen = BTreeSet::new();
    let cases: Vec<Case> = rows
        .map(|(i, l)| {
            let f: Vec<&str> = l.split('\t').collect();
            let line = i + 1;
            assert!(f.len() >= 9, "expected.tsv:{line}: {} columns: {l:?}", f.len());
            let opt = |s: &str| (s != "-").then(|| s.to_owned());
            let expect = match f[6] {
                "ok" => {
                    let kv: BTreeMap<&str, &str> = f[7].split_whitespace().filter_map(|p| p.split_once('=')).collect();
                    Expect::Ok {
                        secs: kv.get("secs").and_then(|v| v.parse().ok()).unwrap_or_else(|| {
                            assert!(
                                f[1] == "info" || f[1] == "prosody",
                                "expected.tsv:{line}: ok needs secs="
                            );
                            0.0
                        }),
                        slack: kv.get("slack").map_or(0, |v| v.parse().expect("slack")),
                    }
                }
                "error" => {
                    assert!(
                        !f[7].trim().is_empty(),
                        "expected.tsv:{line}: an error row needs its fragment"
                    );
                    Expect::Error(f[7].to_owned())
                }
                other => panic!("expected.tsv:{line}: expect is {other:?}, not ok/error"),
            };
            assert!(
                ["generate", "fbank", "prosody", "info"].contains(&f[1]),
                "expected.tsv:{line}: command {:?}",
                f[1]
            );
            assert!(
                ["always", "slow", "bug"].contains(&f[5]),
                "expected.tsv:{line}: run {:?}",
                f[5]
            );
            assert!(
                f[5] != "bug" || f.get(9).is_some_and(|c| !c.trim().is_empty()),
                "expected.tsv:{line}: a bug row says what the code does now (column current)"
            );
            assert!(
                seen.insert(f[0].to_owned()),
                "expected.tsv:{line}: duplicate case {:?}",
                f[0]
            );
            Case {
                line,
                case: f[0].to_owned(),
                command: f[1].to_owned(),
                audio: opt(f[2]),
                model: opt(f[3]),
                args: if f[4] == "-" {
                    vec![]
                } else {
                    f[4].split_whitespace().map(str::to_owned).collect()
                },
                slow: f[5] == "slow",
                bug: f[5] == "bug",
                expect,
            }
        })
        .collect();
    // Every generated input is used by some row, and every row's inputs exist.
    let known: BTreeSet<&str> = generate::INPUTS.iter().map(|(n, _)| *n).collect();
    let used: BTreeSet<&str> = cases
        .iter()
        .flat_map(|c| [c.audio.as_deref(), c.model.as_deref()])
        .flatten()
        .filter(|n| *n != "tiny")
        .collect();
    let unknown: Vec<_> = used.difference(&known).collect();
    let unused: Vec<_> = known.difference(&used).collect();
    assert!(
        unknown.is_empty(),
        "rows name inputs the generator does not make: {unknown:?}"
    );
    assert!(unused.is_empty(), "inputs no row uses: {unused:?}");
    cases
}

/// The corpus written into a temporary directory: `in/NAME` for each input `rows` use.
struct Corpus {
    dir: tempfile::TempDir,
}

impl Corpus {
    fn new(rows: &[Case]) -> Self {
        let dir = tempfile::tempdir().expect("tempdir");
        std::fs::create_dir(dir.path().join("in")).unwrap();
        let ctx = generate::Ctx {
            model: fixtures_dir().join("model_tiny.safetensors"),
            audio_fixtures: Path::new(env!("CARGO_MANIFEST_DIR")).join("../s2m-core/tests/fixtures/audio"),
        };
        let needed: BTreeSet<&str> = rows
            .iter()
            .flat_map(|c| [c.audio.as_deref(), c.model.as_deref()])
            .flatten()
            .collect();
        for (name, make) in generate::INPUTS {
            if needed.contains(name) {
                std::fs::write(dir.path().join("in").join(name), make(&ctx)).unwrap();
            }
        }
        Self { dir }
    }

    fn input(&self, name: &str) -> PathBuf {
        if name == "tiny" {
            return fixtures_dir().join("model_tiny.safetensors");
        }
        self.dir.path().join("in").join(name)
    }
}

fn s2m(args: &[String]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_s2m"))
        .args(args)
        // As in cli.rs: the binary must be quiet on headless machines on its own.
        .env_remove("NODEVICE_SELECT")
        .env_remove("RUST_LOG")
        .env_remove("RUST_BACKTRACE")
        .output()
        .expect("spawn s2m")
}

fn p(path: &Path) -> String {
    path.to_str().expect("utf-8 temp path").to_owned()
}

/// The argv of a row writing its output(s) to `outs`.
fn argv(c: &Case, corpus: &Corpus, outs: &[PathBuf]) -> Vec<String> {
    let mut a = vec![c.command.clone()];
    if let Some(audio) = &c.audio {
        a.push(p(&corpus.input(audio)));
    }
    if let Some(m) = &c.model {
        if c.command != "info" {
            a.push("--model".into());
        }
        a.push(p(&corpus.input(m)));
    }
    for o in outs {
        a.extend(["-o".into(), p(o)]);
    }
    if c.command == "generate" {
        a.extend(QUICK.iter().map(|s| s.to_string()));
    }
    a.extend(c.args.iter().cloned());
    a
}

/// What a run did, one line, for the report.
fn outcome(out: &Output) -> String {
    let stderr = String::from_utf8_lossy(&out.stderr);
    match out.status.code() {
        Some(0) => "ok".into(),
        Some(k) => format!("exit {k}: {}", stderr.trim_end().replace('\n', " | ")),
        None => format!("killed by a signal: {}", stderr.trim_end().replace('\n', " | ")),
    }
}

fn read_npy(path: &Path) -> Result<ArrayD<f32>, String> {
    let f = std::fs::File::open(path).map_err(|e| format!("{}: {e}", path.display()))?;
    ArrayD::<f32>::read_npy(f).map_err(|e| format!("{}: {e}", path.display()))
}

/// Sanity of an `ok` row's output array.
fn check_array(c: &Case, a: &ArrayD<f32>) -> Result<(), String> {
    let Expect::Ok { secs, slack } = c.expect else {
        unreachable!()
    };
    if let Some(i) = a.iter().position(|v| !v.is_finite()) {
        return Err(format!(
            "non-finite value {} at flat index {i}",
            a.as_slice().unwrap()[i]
        ));
    }
    let n16 = (secs * 16000.0).round() as i64;
    let (want_frames, cols) = match c.command.as_str() {
        // pipeline.rs: N = samples_16k · 30 / 16000, at least 1.
        "generate" => ((n16 * 30 / 16000).max(1), 129),
        // Kaldi snip_edges: 1 + (n - 400) / 160 frames of 80 bins.
        "fbank" => (1 + (n16 - 400).div_euclid(160), 80),
        "prosody" => {
            let norm = a.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>().sqrt();
            if a.ndim() != 1 || a.len() != 16 || (norm - 1.0).abs() > 1e-3 {
                return Err(format!("prosody: shape {:?}, L2 norm {norm} (want [16], 1)", a.shape()));
            }
            return Ok(());
        }
        other => unreachable!("{other}"),
    };
    let shape = a.shape();
    let ok = shape.len() == 2 && shape[1] == cols && (shape[0] as i64 - want_frames).unsigned_abs() as usize <= slack;
    if !ok {
        return Err(format!(
            "shape {shape:?}, want [{want_frames} ± {slack}, {cols}] ({secs} s)"
        ));
    }
    Ok(())
}

/// Files in `dir` other than `keep` (temporary leftovers, outputs that should not exist).
fn strays(dir: &Path, keep: &[&Path]) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|f| !keep.contains(&f.as_path()))
        .map(|f| f.file_name().unwrap().to_string_lossy().into_owned())
        .collect()
}

/// The rules every run obeys, whatever the row expects, known bugs included: exit 0 or 1, no
/// panic text; on failure one `s2m: error:` line; on success a quiet stderr.
fn universal(out: &Output) -> Vec<String> {
    let stderr = String::from_utf8_lossy(&out.stderr);
    let mut bad = Vec::new();
    match out.status.code() {
        Some(0) => {
            if !stderr.trim().is_empty() {
                bad.push(format!("stderr not empty on success: {stderr}"));
            }
        }
        Some(1) => {
            let lines: Vec<&str> = stderr.trim_end().lines().collect();
            if lines.len() != 1 || !lines[0].starts_with("s2m: error: ") {
                bad.push(format!("stderr is not one `s2m: error:` line: {stderr}"));
            }
        }
        _ => bad.push(format!(
            "exit status {:?} (0 or 1 expected; 101 = panic): {stderr}",
            out.status
        )),
    }
    for text in ["panicked", "RUST_BACKTRACE", "stack backtrace"] {
        if stderr.contains(text) {
            bad.push(format!("panic text {text:?} on stderr: {stderr}"));
        }
    }
    bad
}

/// Whether a run gave the row's expected outcome: success, or an error that names the file
/// and contains the fragment (the output's sanity is checked apart).
fn expectation(c: &Case, out: &Output) -> Result<(), String> {
    let stderr = String::from_utf8_lossy(&out.stderr);
    match (&c.expect, out.status.code()) {
        (Expect::Ok { .. }, Some(0)) => Ok(()),
        (Expect::Error(_), Some(1)) if !stderr.contains(c.named_file()) => Err(format!(
            "the error does not name {}: {}",
            c.named_file(),
            stderr.trim_end()
        )),
        (Expect::Error(fragment), Some(1)) if stderr.contains(fragment.as_str()) => Ok(()),
        (Expect::Error(fragment), Some(1)) => Err(format!("the error lacks {fragment:?}: {}", stderr.trim_end())),
        (Expect::Ok { .. }, _) => Err(format!("expected ok, got {}", outcome(out))),
        (Expect::Error(fragment), _) => Err(format!("expected an error with {fragment:?}, got {}", outcome(out))),
    }
}

/// Run one row. Returns the first run's outcome line, and `Err` listing what was wrong.
fn run_case(c: &Case, corpus: &Corpus) -> (String, Result<(), String>) {
    let dir = corpus.dir.path().join("out").join(&c.case);
    std::fs::create_dir_all(&dir).unwrap();
    let fresh = dir.join("new.npy");
    let existing = dir.join("existing.npy");
    let failing = matches!(c.expect, Expect::Error(_));
    // Broken rules (always a failure) and missed expectations (a failure unless a known bug).
    let mut broken = Vec::new();
    let mut missed = Vec::new();
    // Each run: its outputs, and whether `existing` is made first.
    let runs: Vec<(Vec<PathBuf>, bool)> = match (c.command.as_str(), failing) {
        ("info", _) => vec![(vec![], false)],
        // generate takes several -o: a fresh path and an existing file in one run.
        ("generate", _) => vec![(vec![fresh.clone(), existing.clone()], failing)],
        // fbank and prosody take one: a fresh path, then an existing file.
        (_, true) => vec![(vec![fresh.clone()], false), (vec![existing.clone()], true)],
        (_, false) => vec![(vec![fresh.clone()], false)],
    };
    let mut first = None;
    for (outs, precreate) in runs {
        if precreate {
            std::fs::write(&existing, PRECIOUS).unwrap();
        }
        let out = s2m(&argv(c, corpus, &outs));
        first.get_or_insert_with(|| outcome(&out));
        broken.extend(universal(&out));
        if let Err(e) = expectation(c, &out) {
            missed.push(e);
        }
        let stdout = String::from_utf8_lossy(&out.stdout);
        match out.status.code() {
            Some(0) if c.command == "info" => {
                if !(stdout.contains("preset:") && stdout.contains("parameters:")) {
                    missed.push(format!("info printed no description: {stdout}"));
                }
            }
            Some(0) => {
                for o in &outs {
                    if let Err(e) = read_npy(o).and_then(|a| check_array(c, &a)) {
                        missed.push(e);
                    }
                }
            }
            _ if c.command == "info" => {
                if !stdout.is_empty() {
                    broken.push(format!("info printed on failure: {stdout}"));
                }
            }
            _ => {
                if fresh.exists() {
                    broken.push("a failed run created its output".into());
                }
                if precreate && std::fs::read(&existing).ok().as_deref() != Some(PRECIOUS) {
                    broken.push("a failed run changed an existing output".into());
                }
                let keep: Vec<&Path> = if precreate { vec![existing.as_path()] } else { vec![] };
                let left = strays(&dir, &keep);
                if !left.is_empty() {
                    broken.push(format!("files left behind by a failed run: {left:?}"));
                }
            }
        }
        for f in [&fresh, &existing] {
            let _ = std::fs::remove_file(f);
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    let first = first.unwrap_or_default();
    if c.bug && missed.is_empty() {
        broken.push("marked `bug`, but the row passes now: set its run to `always` and clear `current`".into());
    }
    if !c.bug {
        broken.extend(missed);
    }
    let result = if broken.is_empty() {
        Ok(())
    } else {
        Err(broken.join("; "))
    };
    (first, result)
}

fn run_rows(slow: bool) {
    let rows: Vec<Case> = parse_table().into_iter().filter(|c| c.slow == slow).collect();
    let corpus = Corpus::new(&rows);
    let mut failures = Vec::new();
    let (mut oks, mut errors, mut bugs) = (0, 0, 0);
    for c in &rows {
        let t = Instant::now();
        let (what, r) = run_case(c, &corpus);
        match c.expect {
            Expect::Ok { .. } => oks += 1,
            Expect::Error(_) => errors += 1,
        }
        bugs += usize::from(c.bug);
        // The report: every row's actual outcome (`-- --nocapture` shows it).
        let verdict = match (&r, c.bug) {
            (Err(_), _) => "FAIL",
            (Ok(()), true) => "bug",
            (Ok(()), false) => "pass",
        };
        println!(
            "{verdict:<4} {:<28} {:<8} {:>6.2}s  {what}",
            c.case,
            c.command,
            t.elapsed().as_secs_f64()
        );
        if let Err(e) = r {
            failures.push(format!("expected.tsv:{} {} ({}): {e}", c.line, c.case, c.command));
        }
    }
    println!(
        "{} rows: {oks} ok, {errors} error expected; {bugs} known bugs",
        rows.len()
    );
    assert!(
        failures.is_empty(),
        "{} of {} rows failed:\n{}",
        failures.len(),
        rows.len(),
        failures.join("\n")
    );
}

#[test]
fn corpus_rows_through_the_binary() {
    run_rows(false);
}

#[test]
#[ignore = "the 1-hour WAV: minutes in a debug build (run with --ignored)"]
fn corpus_slow_rows_through_the_binary() {
    run_rows(true);
}

/// Every audio input through `read_audio` and `load_16k`, every model input through
/// `Model::load`, under `catch_unwind`: `Ok` or `Err`, never a panic. An input that an `ok`
/// row uses must load here too, and a model that fails to load must be named by the error.
fn library_no_panics(slow: bool) {
    let rows: Vec<Case> = parse_table().into_iter().filter(|c| c.slow == slow).collect();
    let corpus = Corpus::new(&rows);
    let mut failures = Vec::new();
    let audio: BTreeSet<&str> = rows.iter().filter_map(|c| c.audio.as_deref()).collect();
    let models: BTreeSet<&str> = rows
        .iter()
        .filter_map(|c| c.model.as_deref())
        .filter(|m| *m != "tiny")
        .collect();
    // Rows (not known bugs) that expect success with this input.
    let ok_with = |name: &str| {
        rows.iter().any(|c| {
            !c.bug && matches!(c.expect, Expect::Ok { .. }) && [&c.audio, &c.model].contains(&&Some(name.to_owned()))
        })
    };
    for name in audio {
        let path = corpus.input(name);
        let read = catch_unwind(AssertUnwindSafe(|| {
            s2m::core::audio::read_audio(&path, Downmix::Average)
        }));
        let at16 = catch_unwind(AssertUnwindSafe(|| {
            load_16k(&AudioInput::Path(&path), Downmix::Channel0)
        }));
        match (&read, &at16) {
            (Err(_), _) | (_, Err(_)) => failures.push(format!("{name}: the library panicked")),
            (Ok(r), Ok(l)) => {
                println!(
                    "{name:<32} read_audio: {}",
                    r.as_ref().map_or_else(
                        |e| e.to_string(),
                        |w| format!("{} samples at {} Hz", w.samples.len(), w.sample_rate)
                    )
                );
                if ok_with(name) && (r.is_err() || l.is_err()) {
                    failures.push(format!(
                        "{name}: an ok row reads it, but read_audio: {:?}, load_16k: {:?}",
                        r.as_ref().err(),
                        l.as_ref().err()
                    ));
                }
                if let (Ok(r), Ok(l)) = (r, l)
                    && (r.samples.iter().any(|v| !v.is_finite()) || l.iter().any(|v| !v.is_finite()))
                {
                    failures.push(format!("{name}: decoded to non-finite samples"));
                }
            }
        }
    }
    for name in models {
        let path = corpus.input(name);
        let loaded = catch_unwind(AssertUnwindSafe(|| Model::load(&path)));
        let want_ok = ok_with(name);
        match loaded {
            Err(_) => failures.push(format!("{name}: Model::load panicked")),
            Ok(r) => {
                println!(
                    "{name:<32} Model::load: {}",
                    r.as_ref().map_or_else(|e| e.to_string(), |_| "ok".into())
                );
                match (r, want_ok) {
                    (Err(e), true) => failures.push(format!("{name}: Model::load: {e}; a row expects ok")),
                    (Err(e), false) if !e.to_string().contains(name) => {
                        failures.push(format!("{name}: Model::load's error does not name the file: {e}"))
                    }
                    _ => {}
                }
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn corpus_inputs_never_panic_the_library() {
    library_no_panics(false);
}

#[test]
#[ignore = "the 1-hour WAV: minutes in a debug build (run with --ignored)"]
fn corpus_slow_inputs_never_panic_the_library() {
    library_no_panics(true);
}
