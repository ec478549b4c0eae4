//! Write a motion preview page (`export::html`) for a synthetic clip: the default 44-joint
//! skeleton (`Skeleton::default_smplx_like`) gesturing with sinusoids, over a tone, through
//! `export::json` exactly as a generated motion would be.
//! `tests/browser/` runs it to get a page to drive in headless Chromium.
//!
//! ```text
//! cargo run -p s2m-core --example write_preview -- OUT.html [SECONDS]
//! ```

use std::f64::consts::TAU;
use std::path::Path;

use ndarray::Array2;
use s2m_core::export::html::write_html_page;
use s2m_core::export::{MOTION_DIM, Skeleton, json, write_atomic};

/// Frames per second (the model's).
const FPS: u32 = 30;

/// Local axis-angle of a joint at time `t`: arms lowered from the T-pose and waving, elbows
/// and fingers flexing, head nodding, spine swaying.
fn rotation(name: &str, t: f64) -> [f64; 3] {
    let wave = |hz: f64, phase: f64| (TAU * hz * t + phase).sin();
    let (sign, part) = match name.split_once('_') {
        Some(("left", p)) => (1.0, p),
        Some(("right", p)) => (-1.0, p),
        _ => (1.0, name),
    };
    match part {
        "spine1" | "spine2" | "spine3" => [0.03 * wave(0.4, 0.0), 0.06 * wave(0.3, 1.0), 0.04 * wave(0.5, 0.0)],
        "neck" => [0.1 * wave(0.8, 0.0), 0.2 * wave(0.3, 0.5), 0.0],
        "head" => [0.15 * wave(1.1, 0.3), 0.1 * wave(0.4, 0.0), 0.05 * wave(0.7, 0.0)],
        "collar" => [0.0, 0.0, sign * 0.05 * wave(0.6, 0.0)],
        "shoulder" => [
            0.0,
            -sign * (0.3 + 0.3 * wave(0.5, sign)),
            -sign * (1.1 - 0.35 * wave(0.7, sign)),
        ],
        "elbow" => [0.0, -sign * (0.9 + 0.5 * wave(0.9, 0.5 * sign)), 0.0],
        "wrist" => [0.3 * wave(1.3, 0.0), 0.0, sign * 0.2 * wave(1.0, 1.0)],
        finger if finger.starts_with("thumb") => [0.0, -sign * (0.2 + 0.2 * wave(1.2, 0.0)), 0.0],
        finger => {
            let phase = finger.len() as f64; // a different phase per finger name
            [0.0, 0.0, -sign * (0.35 + 0.3 * wave(1.2, phase))]
        }
    }
}

/// `seconds` of this motion at [`FPS`]: `[T, 129]` axis-angle, group `k − 1` driving joint
/// `k` of `skeleton` (SPEC §6 order).
fn motion(seconds: f64, skeleton: &Skeleton) -> Array2<f32> {
    let frames = (seconds * f64::from(FPS)).round() as usize;
    Array2::from_shape_fn((frames, MOTION_DIM), |(f, c)| {
        let t = f as f64 / f64::from(FPS);
        rotation(&skeleton.names[1 + c / 3], t)[c % 3] as f32
    })
}

/// `seconds` of a 180 Hz tone with syllable-like 4 Hz bursts, at 16 kHz.
fn tone(seconds: f64) -> Vec<f32> {
    let n = (seconds * 16_000.0).round() as usize;
    (0..n)
        .map(|i| {
            let t = i as f64 / 16_000.0;
            let envelope = (TAU * 2.0 * t).sin().abs();
            (0.3 * envelope * (TAU * 180.0 * t).sin()) as f32
        })
        .collect()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (out, seconds) = match args.as_slice() {
        [out] => (out.as_str(), 3.0),
        [out, s] => (out.as_str(), s.parse::<f64>()?),
        _ => return Err("usage: write_preview OUT.html [SECONDS]".into()),
    };
    if !(seconds > 0.0 && seconds <= 600.0) {
        return Err(format!("SECONDS must be in (0, 600], got {seconds}").into());
    }
    let skeleton = Skeleton::default_smplx_like();
    let motion_json = json::to_json_string(motion(seconds, &skeleton).view(), FPS, &skeleton)?;
    let audio = tone(seconds);
    write_atomic(Path::new(out), |w| {
        write_html_page(w, &motion_json, &audio, "s2m preview: synthetic motion")
    })?;
    println!("{out}");
    Ok(())
}
