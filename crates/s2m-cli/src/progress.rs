//! The progress bar of `generate` and `batch` (windows × steps and time left, on stderr, off
//! with `--quiet` or when stderr is not a terminal), and Ctrl-C: the first interrupt cancels the
//! generation at the next diffusion step (nothing is written, exit status 130); a second one
//! exits at once (outputs are only ever renamed into place whole, so none is partial).

use std::io::IsTerminal;
use std::ops::ControlFlow;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use s2m::core::windowed::{Progress, ProgressObserver};

/// Set by the Ctrl-C handler.
static INTERRUPTED: AtomicBool = AtomicBool::new(false);

/// Install the Ctrl-C handler (once, at start-up).
pub fn install_interrupt_handler() {
    let result = ctrlc::set_handler(|| {
        if INTERRUPTED.swap(true, Ordering::SeqCst) {
            eprintln!("\ns2m: interrupted twice, exiting");
            std::process::exit(130);
        }
    });
    if let Err(e) = result {
        log::warn!("cannot handle Ctrl-C ({e}); an interrupt will stop s2m abruptly");
    }
}

/// Whether Ctrl-C was pressed.
pub fn interrupted() -> bool {
    INTERRUPTED.load(Ordering::SeqCst)
}

/// A bar, or nothing when it is off.
pub struct Bar {
    bar: Option<ProgressBar>,
}

impl Bar {
    pub fn new(quiet: bool, input: &Path) -> Self {
        if quiet || !std::io::stderr().is_terminal() {
            return Self { bar: None };
        }
        let bar = ProgressBar::with_draw_target(None, ProgressDrawTarget::stderr());
        let style = ProgressStyle::with_template("{prefix} {msg} [{bar:30}] {percent:>3}% eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> ");
        bar.set_style(style);
        bar.set_prefix(
            input
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
        );
        Self { bar: Some(bar) }
    }

    /// The observer that moves the bar (when on) and cancels the run on Ctrl-C.
    pub fn observer(&self) -> Option<Arc<dyn ProgressObserver>> {
        let bar = self.bar.clone();
        Some(Arc::new(move |p: &Progress| {
            if let Some(bar) = &bar {
                let windows = p.windows.unwrap_or(p.window + 1).max(p.window + 1);
                bar.set_length((windows * p.steps) as u64);
                bar.set_position((p.window * p.steps + p.step) as u64);
                bar.set_message(format!("window {}/{windows} step {}/{}", p.window + 1, p.step, p.steps));
            }
            if interrupted() {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        }))
    }

    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}
