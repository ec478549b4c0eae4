//! The rig exports of motion the bundled demo model generates (`assets/models/s2m-demo.safetensors`,
//! the CPU sampler, default options), read back from the file a user opens: the hands of the
//! default skeleton ([`Skeleton::default_smplx_like`], our relaxed hand as the hand rest pose)
//! stay in a natural range on real speech, and the rest pose alone is a relaxed curl.
//!
//! Metric: a finger joint's flexion is the twist angle of its exported LOCAL rotation (the JSON's
//! quaternion: predicted axis-angle + the rest pose, composed as the exporters compose it) about
//! the joint's bending axis ([`hand_pose::flexion_deg`], [`hand_pose::bend_axis`]); positive
//! curls toward the palm.
//!
//! The speech is `../shared/data/speech/talkshow_demo_1st-page.wav` (12.8 s of a real speaker,
//! evaluation only, never copied here). Without that folder the clip test says so and passes,
//! unless `S2M_REQUIRE_DATA=1`, which makes its absence a failure (as for the Python tests).

use std::path::PathBuf;

use glam::DQuat;
use ndarray::Array2;
use s2m_core::diffusion::CpuSampler;
use s2m_core::export::hand_pose::{self, RELAXED_FLEXION_DEG};
use s2m_core::export::{MOTION_DIM, Skeleton, json};
use s2m_core::pipeline::{AudioInput, GenerateOptions, Model, generate};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Flexion (degrees) of every finger joint in every frame of `motion` exported as JSON on
/// `sk`: `(joint name, per-frame flexion)` for the 30 hand joints.
fn finger_flexion(motion: &Array2<f32>, sk: &Skeleton) -> Vec<(String, Vec<f64>)> {
    let text = json::to_json_string(motion.view(), 30, sk).expect("json");
    let doc: serde_json::Value = serde_json::from_str(&text).expect("parse");
    let rows = doc["quaternions"].as_array().expect("quaternions");
    let names = doc["joints"].as_array().expect("joints");
    let smplx = doc["smplx_joints"].as_array().expect("smplx_joints");
    (0..names.len())
        .filter_map(|k| {
            let axis = hand_pose::bend_axis(smplx[k].as_u64().expect("index") as usize)?;
            let flex = rows
                .iter()
                .map(|row| {
                    let q = |i: usize| row[4 * k + i].as_f64().expect("number");
                    hand_pose::flexion_deg(DQuat::from_xyzw(q(0), q(1), q(2), q(3)), axis)
                })
                .collect();
            Some((names[k].as_str().expect("name").to_string(), flex))
        })
        .collect()
}

#[test]
fn default_hands_stay_natural_on_generated_motion() {
    let audio = repo().join("../shared/data/speech/talkshow_demo_1st-page.wav");
    if !audio.is_file() {
        let msg = format!("{} not found (the shared data folder, ../shared/data)", audio.display());
        assert!(
            std::env::var("S2M_REQUIRE_DATA").as_deref() != Ok("1"),
            "S2M_REQUIRE_DATA=1: {msg}"
        );
        eprintln!("skipped: {msg}");
        return;
    }
    let model = Model::load(repo().join("assets/models/s2m-demo.safetensors")).expect("demo model");
    // What `s2m generate` does by default: DDIM-20, the model's guidance, seed 0, one sample.
    let opts = GenerateOptions::default();
    let mut sampler = CpuSampler::new(&model.denoiser);
    let out = generate(&model, &AudioInput::Path(&audio), &opts, &mut sampler).expect("generate");
    let motion = out.sample(0);
    let frames = motion.nrows();
    let per_joint = finger_flexion(&motion, &Skeleton::default_smplx_like());
    assert_eq!(per_joint.len(), 30);
    assert!(frames > 350, "{frames} frames for 12.8 s");
    // Bound: every finger joint flexed between -10° (slight hyperextension) and 100° in at
    // least 99% of the frames: a natural hand. Without a rest pose (a flat hand plus the
    // prediction) or with one of the wrong sign, fingers bend backwards far more often.
    const RANGE: std::ops::RangeInclusive<f64> = -10.0..=100.0;
    const MIN_INSIDE: f64 = 0.99;
    let mut worst = (String::new(), f64::INFINITY);
    for (name, f) in &per_joint {
        let inside = f.iter().filter(|x| RANGE.contains(x)).count() as f64 / f.len() as f64;
        let (lo, hi) = f
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
        eprintln!(
            "{name:>14}: flexion {lo:6.1}° .. {hi:6.1}°, {:.1}% in [-10°, 100°]",
            100.0 * inside
        );
        if inside < worst.1 {
            worst = (name.clone(), inside);
        }
    }
    eprintln!(
        "{frames} frames; least natural joint {} ({:.1}%)",
        worst.0,
        100.0 * worst.1
    );
    assert!(
        worst.1 >= MIN_INSIDE,
        "{}: flexion in [-10°, 100°] in {:.1}% of {frames} frames, need {:.0}%",
        worst.0,
        100.0 * worst.1,
        100.0 * MIN_INSIDE
    );
}

#[test]
fn default_rest_pose_is_a_relaxed_curl() {
    // Zero motion is the rest pose itself: each finger joint's exported rotation is the rest
    // pose alone.
    let sk = Skeleton::default_smplx_like();
    let zero = Array2::<f32>::zeros((1, MOTION_DIM));
    let flex = finger_flexion(&zero, &sk);
    assert_eq!(flex.len(), 30);
    // Bound: every proximal, middle and distal joint (thumb included) flexed 5–45°: curled,
    // neither flat nor fisted.
    for (name, f) in &flex {
        eprintln!("{name:>14}: rest flexion {:5.1}°", f[0]);
        assert!(
            (5.0..=45.0).contains(&f[0]),
            "{name}: rest flexion {:.1}°, want 5–45°",
            f[0]
        );
    }
    // A gentle curl increasing from the index to the little finger at the knuckles, both hands.
    for side in ["left", "right"] {
        let at = |finger: &str| {
            flex.iter()
                .find(|(n, _)| *n == format!("{side}_{finger}1"))
                .map(|(_, f)| f[0])
                .expect("joint")
        };
        let knuckles = ["index", "middle", "ring", "pinky"].map(at);
        assert!(knuckles.windows(2).all(|w| w[0] < w[1]), "{side} knuckles {knuckles:?}");
    }
    assert!(
        RELAXED_FLEXION_DEG
            .iter()
            .all(|(_, j)| j.iter().all(|&d| (5.0..=45.0).contains(&d)))
    );
}
