//! A self-contained HTML preview of one motion: a single file that plays the speech and draws
//! the figure in 3D, for looking at a result in any browser without installing anything.
//!
//! The page needs no network at all: the motion JSON (the `"s2m-motion"` v1 schema of
//! [`super::json`], e.g. from [`super::json::to_json_string`]) sits in a
//! `<script type="application/json">`, the figure ([`BodyMesh::build`] on the JSON's skeleton:
//! the same one the GLB holds) in another, the audio is a 16-bit PCM WAV `data:` URI, and the
//! drawing code (`html/preview.js`: plain JavaScript that skins the figure on the CPU and draws
//! it shaded with WebGL — depth-tested, two directional lights — or, where WebGL is not
//! available, with Canvas 2D triangles sorted back to front) and style (`html/preview.css`) are
//! compiled in with `include_str!`. A Content-Security-Policy `<meta>` forbids loading
//! anything else.
//!
//! In the page: play, pause, a scrub slider (frame number and time shown), orbit by dragging,
//! zoom with the wheel, double-click to reset the view, space to play or pause. Playback is
//! clocked by the audio element's `currentTime`; when the audio cannot play (autoplay blocked,
//! no output device) it falls back to `performance.now()`, so the figure moves anyway.
//!
//! `tests/browser/` drives a page like this one in headless Chromium.

use std::io::Write;

use serde::Deserialize;

use super::io_err;
use super::json::{FORMAT, VERSION};
use super::mesh::BodyMesh;
use crate::audio::SAMPLE_RATE;
use crate::error::{Error, Result};

const TEMPLATE: &str = include_str!("html/preview.html");
const CSS: &str = include_str!("html/preview.css");
const JS: &str = include_str!("html/preview.js");

/// Most audio samples a page embeds: 2^25, about 35 min at 16 kHz (a 64 MiB WAV, 85 MiB of
/// base64). Longer audio is refused before anything is encoded.
pub const MAX_PAGE_AUDIO_SAMPLES: usize = 1 << 25;

/// The page for `motion_json` (the `"s2m-motion"` v1 JSON) with `audio_16k` (mono, 16 kHz,
/// `[-1, 1]`; clipped outside; empty for a page without sound), titled `title`.
///
/// Errors: `InvalidArgument` when the JSON does not follow the schema (format, version, fps,
/// frames, one parent and offset per joint with parents before children, `4 × joints`
/// quaternion numbers per frame) or the audio is longer than [`MAX_PAGE_AUDIO_SAMPLES`];
/// `NonFinite` for a NaN or infinite sample.
pub fn html_page(motion_json: &str, audio_16k: &[f32], title: &str) -> Result<String> {
    let parts = Parts::new(motion_json, audio_16k, title)?;
    let mut page = String::with_capacity(TEMPLATE.len() + CSS.len() + JS.len() + parts.len());
    parts.render(&mut |s| {
        page.push_str(s);
        Ok(())
    })?;
    Ok(page)
}

/// [`html_page`] written to `out` piece by piece (for [`super::write_atomic`]); a write
/// failure is `Error::Io` with path `<writer>`.
pub fn write_html_page(out: &mut dyn Write, motion_json: &str, audio_16k: &[f32], title: &str) -> Result<()> {
    let parts = Parts::new(motion_json, audio_16k, title)?;
    parts.render(&mut |s| out.write_all(s.as_bytes()).map_err(io_err))?;
    out.flush().map_err(io_err)
}

/// The fields of the motion JSON the page relies on (others, such as `smplx_joints`, pass
/// through untouched).
#[derive(Deserialize)]
struct MotionSchema {
    format: String,
    version: u32,
    fps: f64,
    frames: usize,
    joints: Vec<String>,
    parents: Vec<i64>,
    offsets: Vec<[f64; 3]>,
    quaternions: Vec<Vec<f64>>,
}

/// Checks the motion JSON against the schema; returns it parsed.
fn check_motion(motion_json: &str) -> Result<MotionSchema> {
    let bad = |msg: String| Error::InvalidArgument(format!("motion JSON: {msg}"));
    let m: MotionSchema = serde_json::from_str(motion_json).map_err(|e| bad(e.to_string()))?;
    if m.format != FORMAT || m.version != VERSION {
        return Err(bad(format!(
            "format {:?} version {}, expected {FORMAT:?} version {VERSION}",
            m.format, m.version
        )));
    }
    if !(m.fps.is_finite() && m.fps > 0.0) {
        return Err(bad(format!("fps {} is not positive", m.fps)));
    }
    let joints = m.joints.len();
    if joints == 0 || m.parents.len() != joints || m.offsets.len() != joints {
        return Err(bad(format!(
            "{joints} joints, {} parents, {} offsets (need one of each per joint, at least one)",
            m.parents.len(),
            m.offsets.len()
        )));
    }
    for (j, &p) in m.parents.iter().enumerate() {
        let ok = if j == 0 { p == -1 } else { p >= 0 && (p as usize) < j };
        if !ok {
            return Err(bad(format!(
                "parent of joint {j} ({}) is {p}; joint 0 is the root (-1) and every other \
                 joint's parent comes before it",
                m.joints[j]
            )));
        }
    }
    if m.frames == 0 || m.quaternions.len() != m.frames {
        return Err(bad(format!(
            "frames is {} but there are {} quaternion rows (need the same, at least one)",
            m.frames,
            m.quaternions.len()
        )));
    }
    if let Some((f, row)) = m
        .quaternions
        .iter()
        .enumerate()
        .find(|(_, row)| row.len() != 4 * joints)
    {
        return Err(bad(format!(
            "frame {f} holds {} numbers, expected 4 × {joints} joints = {}",
            row.len(),
            4 * joints
        )));
    }
    Ok(m)
}

/// The figure of the motion's skeleton as the page's `s2m-body` JSON: `positions` and
/// `normals` (3 numbers per vertex, rest pose, metres; rounded to 0.1 mm and 0.001), `colors`
/// (3 sRGB bytes per vertex), `joints` (the joint each vertex follows) and `indices` (3 per
/// triangle, counter-clockwise seen from outside). Numbers only, so no `<` can occur.
fn body_json(m: &MotionSchema) -> String {
    let parents: Vec<Option<usize>> = m.parents.iter().map(|&p| usize::try_from(p).ok()).collect();
    let offsets: Vec<[f32; 3]> = m.offsets.iter().map(|o| o.map(|x| x as f32)).collect();
    let mesh = BodyMesh::build(&m.joints, &parents, &offsets);
    let round = |x: f32, scale: f64| (f64::from(x) * scale).round() / scale;
    let flat = |v: &[[f32; 3]], scale: f64| -> Vec<f64> { v.iter().flatten().map(|&x| round(x, scale)).collect() };
    serde_json::json!({
        "positions": flat(&mesh.positions, 1e4),
        "normals": flat(&mesh.normals, 1e3),
        "colors": mesh.colors.iter().flatten().collect::<Vec<_>>(),
        "joints": mesh.joints,
        "indices": mesh.indices,
    })
    .to_string()
}

/// Everything the template's placeholders stand for, computed once.
struct Parts {
    title: String,
    motion_json: String,
    body_json: String,
    audio_src: String,
}

impl Parts {
    fn new(motion_json: &str, audio_16k: &[f32], title: &str) -> Result<Self> {
        let schema = check_motion(motion_json)?;
        if audio_16k.len() > MAX_PAGE_AUDIO_SAMPLES {
            return Err(Error::InvalidArgument(format!(
                "audio of {} samples is longer than a preview page embeds ({MAX_PAGE_AUDIO_SAMPLES})",
                audio_16k.len()
            )));
        }
        if let Some(i) = audio_16k.iter().position(|x| !x.is_finite()) {
            return Err(Error::NonFinite(format!("audio sample {i} is {}", audio_16k[i])));
        }
        let audio_src = if audio_16k.is_empty() {
            String::new()
        } else {
            format!(
                " src=\"data:audio/wav;base64,{}\"",
                base64(&wav_pcm16(audio_16k, SAMPLE_RATE))
            )
        };
        Ok(Self {
            title: escape_html(title),
            motion_json: escape_script_json(motion_json),
            body_json: body_json(&schema),
            audio_src,
        })
    }

    fn len(&self) -> usize {
        2 * self.title.len() + self.motion_json.len() + self.body_json.len() + self.audio_src.len()
    }

    /// The template with each `{{NAME}}` replaced, in one pass: inserted text is never
    /// scanned for placeholders again.
    fn render(&self, emit: &mut dyn FnMut(&str) -> Result<()>) -> Result<()> {
        let mut rest = TEMPLATE;
        while let Some(start) = rest.find("{{") {
            let Some(len) = rest[start..].find("}}") else {
                break;
            };
            let value = match &rest[start + 2..start + len] {
                "TITLE" => self.title.as_str(),
                "CSS" => CSS,
                "JS" => JS,
                "MOTION_JSON" => self.motion_json.as_str(),
                "BODY_JSON" => self.body_json.as_str(),
                "AUDIO_SRC" => self.audio_src.as_str(),
                _ => &rest[start..start + len + 2], // not ours: kept as it is
            };
            emit(&rest[..start])?;
            emit(value)?;
            rest = &rest[start + len + 2..];
        }
        emit(rest)
    }
}

/// JSON safe inside `<script>`: `<` only occurs inside JSON strings, where `\u003c` means
/// the same, so `</script>` and `<!--` cannot end or confuse the element.
fn escape_script_json(json: &str) -> String {
    json.replace('<', "\\u003c")
}

fn escape_html(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// A mono 16-bit PCM WAV file: the 44-byte RIFF header, then samples as little-endian i16,
/// `round(x · 2^15)` clipped to `[-32768, 32767]` (the inverse of `audio::read_wav`'s
/// `v / 2^15`). `samples` are finite and at most [`MAX_PAGE_AUDIO_SAMPLES`] long.
fn wav_pcm16(samples: &[f32], sample_rate: u32) -> Vec<u8> {
    let data_len = 2 * samples.len() as u32; // fits: MAX_PAGE_AUDIO_SAMPLES = 2^25
    let mut w = Vec::with_capacity(44 + data_len as usize);
    w.extend_from_slice(b"RIFF");
    w.extend_from_slice(&(36 + data_len).to_le_bytes());
    w.extend_from_slice(b"WAVEfmt ");
    w.extend_from_slice(&16u32.to_le_bytes()); // fmt chunk size
    w.extend_from_slice(&1u16.to_le_bytes()); // PCM
    w.extend_from_slice(&1u16.to_le_bytes()); // mono
    w.extend_from_slice(&sample_rate.to_le_bytes());
    w.extend_from_slice(&(2 * sample_rate).to_le_bytes()); // bytes per second
    w.extend_from_slice(&2u16.to_le_bytes()); // bytes per frame
    w.extend_from_slice(&16u16.to_le_bytes()); // bits per sample
    w.extend_from_slice(b"data");
    w.extend_from_slice(&data_len.to_le_bytes());
    for &x in samples {
        let v = (f64::from(x) * 32768.0).round().clamp(-32768.0, 32767.0) as i16;
        w.extend_from_slice(&v.to_le_bytes());
    }
    w
}

/// Standard base64 (RFC 4648 alphabet, `=` padding).
fn base64(bytes: &[u8]) -> String {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            chunk.get(1).copied().unwrap_or(0),
            chunk.get(2).copied().unwrap_or(0),
        ];
        let n = u32::from(b[0]) << 16 | u32::from(b[1]) << 8 | u32::from(b[2]);
        for (i, shift) in [18, 12, 6, 0].into_iter().enumerate() {
            if i <= chunk.len() {
                out.push(char::from(ALPHABET[(n >> shift) as usize & 63]));
            } else {
                out.push('=');
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::audio::{Downmix, read_wav_bytes};

    /// A three-joint chain over `frames` frames, with a joint name that tries to end the script.
    fn motion(frames: usize) -> String {
        let q: Vec<Vec<f64>> = (0..frames)
            .map(|f| {
                let (s, c) = (0.05 * f as f64).sin_cos(); // joint 1 turns about X
                let mut row = [0.0, 0.0, 0.0, 1.0].repeat(3);
                row[4..8].copy_from_slice(&[s, 0.0, 0.0, c]);
                row
            })
            .collect();
        serde_json::json!({
            "format": "s2m-motion", "version": 1, "fps": 30, "frames": frames,
            "joints": ["pelvis", "spine1", "head</script><!--<b>"],
            "parents": [-1, 0, 1],
            "offsets": [[0.0, 1.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.4, 0.0]],
            "smplx_joints": [0, 3, 15],
            "quaternions": q,
        })
        .to_string()
    }

    fn tone(n: usize) -> Vec<f32> {
        (0..n)
            .map(|i| 0.5 * (2.0 * std::f32::consts::PI * 220.0 * i as f32 / 16_000.0).sin())
            .collect()
    }

    /// Text between `open` and the next `close`.
    fn between<'a>(page: &'a str, open: &str, close: &str) -> &'a str {
        let start = page.find(open).expect("opening marker") + open.len();
        let len = page[start..].find(close).expect("closing marker");
        &page[start..start + len]
    }

    fn decode_base64(s: &str) -> Vec<u8> {
        let val = |c: u8| match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            _ => panic!("not base64: {c}"),
        };
        assert_eq!(s.len() % 4, 0);
        let mut out = Vec::new();
        for q in s.as_bytes().chunks(4) {
            let pad = q.iter().filter(|&&c| c == b'=').count();
            let n = q[..4 - pad]
                .iter()
                .enumerate()
                .fold(0u32, |n, (i, &c)| n | u32::from(val(c)) << (18 - 6 * i));
            out.extend_from_slice(&n.to_be_bytes()[1..4 - pad]);
        }
        out
    }

    #[test]
    fn base64_matches_rfc4648_vectors() {
        for (plain, enc) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(plain.as_bytes()), enc);
            assert_eq!(decode_base64(enc), plain.as_bytes());
        }
        let all: Vec<u8> = (0..=255).collect();
        assert_eq!(decode_base64(&base64(&all)), all);
    }

    #[test]
    fn page_loads_nothing_from_the_network() {
        let page = html_page(&motion(10), &tone(1600), "net check").unwrap();
        let lower = page.to_ascii_lowercase();
        for needle in [
            "http:",
            "https:",
            "//cdn",
            "@import",
            "url(",
            "<link",
            "fetch(",
            "xmlhttprequest",
        ] {
            assert!(!lower.contains(needle), "page contains {needle:?}");
        }
        // Every src attribute is a data: URI.
        for (i, _) in lower.match_indices("src=") {
            assert!(lower[i..].starts_with("src=\"data:"), "{}", &page[i..i + 40]);
        }
        assert!(lower.contains("content-security-policy"));
        // Every placeholder was filled; the assets cannot end their own elements.
        assert!(!page.contains("{{"), "unfilled placeholder");
        assert!(!JS.to_ascii_lowercase().contains("</script"));
        assert!(!CSS.to_ascii_lowercase().contains("</style"));
    }

    #[test]
    fn data_uri_is_a_wav_of_the_right_length() {
        let audio = tone(16_000 + 7);
        let page = html_page(&motion(30), &audio, "wav").unwrap();
        let b64 = between(&page, "src=\"data:audio/wav;base64,", "\"");
        let bytes = decode_base64(b64);
        assert_eq!(bytes.len(), 44 + 2 * audio.len());
        let w = read_wav_bytes(&bytes, Downmix::Average).unwrap();
        assert_eq!(w.sample_rate, 16_000);
        assert_eq!(w.samples.len(), audio.len());
        for (i, (&a, &b)) in audio.iter().zip(&w.samples).enumerate() {
            assert!((a - b).abs() <= 0.5 / 32768.0 + 1e-7, "sample {i}: {a} vs {b}");
        }
    }

    #[test]
    fn wav_clips_to_full_scale() {
        let bytes = wav_pcm16(&[-2.0, -1.0, 0.0, 1.0, 2.0], 16_000);
        let v: Vec<i16> = bytes[44..]
            .chunks(2)
            .map(|c| i16::from_le_bytes([c[0], c[1]]))
            .collect();
        assert_eq!(v, [-32768, -32768, 0, 32767, 32767]);
    }

    #[test]
    fn embedded_json_round_trips_and_cannot_end_the_script() {
        let json = motion(12);
        let page = html_page(&json, &tone(100), "json").unwrap();
        let embedded = between(
            &page,
            "<script type=\"application/json\" id=\"s2m-motion\">",
            "</script>",
        );
        assert!(!embedded.contains('<'));
        let a: serde_json::Value = serde_json::from_str(embedded).unwrap();
        let b: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(a, b);
        assert_eq!(a["joints"][2], "head</script><!--<b>");
    }

    #[test]
    fn json_export_output_is_embedded_as_it_is() {
        let m = crate::export::tests::motion(40, 7, 0.5);
        let sk = crate::export::Skeleton::default_smplx_like();
        let json = crate::export::json::to_json_string(m.view(), 30, &sk).unwrap();
        let page = html_page(&json, &tone(16_000 * 40 / 30), "from export::json").unwrap();
        let embedded = between(
            &page,
            "<script type=\"application/json\" id=\"s2m-motion\">",
            "</script>",
        );
        assert_eq!(embedded, json, "no '<' in the export, so embedded byte for byte");
        let v: serde_json::Value = serde_json::from_str(embedded).unwrap();
        assert_eq!(v["frames"], 40);
        assert_eq!(v["joints"].as_array().map(Vec::len), Some(44));
    }

    #[test]
    fn title_is_escaped_and_empty_audio_has_no_src() {
        let page = html_page(&motion(2), &[], "a <b> & \"c\"").unwrap();
        assert!(page.contains("<title>a &lt;b&gt; &amp; &quot;c&quot;</title>"));
        assert!(!page.contains("src="));
        assert!(page.contains("<audio id=\"s2m-audio\" preload=\"auto\"></audio>"));
    }

    #[test]
    fn writer_gives_the_same_page_and_reports_io_errors() {
        let json = motion(5);
        let audio = tone(321);
        let mut buf = Vec::new();
        write_html_page(&mut buf, &json, &audio, "w").unwrap();
        assert_eq!(buf, html_page(&json, &audio, "w").unwrap().into_bytes());

        struct Broken;
        impl Write for Broken {
            fn write(&mut self, _: &[u8]) -> std::io::Result<usize> {
                Err(std::io::Error::other("disk full"))
            }
            fn flush(&mut self) -> std::io::Result<()> {
                Ok(())
            }
        }
        let e = write_html_page(&mut Broken, &json, &audio, "w").unwrap_err();
        assert!(matches!(e, Error::Io { .. }), "{e}");
        assert!(e.to_string().contains("disk full"), "{e}");
    }

    #[test]
    fn page_embeds_the_figure_of_its_skeleton() {
        let m = crate::export::tests::motion(3, 9, 0.2);
        let sk = crate::export::Skeleton::default_smplx_like();
        let json = crate::export::json::to_json_string(m.view(), 30, &sk).unwrap();
        let page = html_page(&json, &[], "figure").unwrap();
        let body: serde_json::Value = serde_json::from_str(between(
            &page,
            "<script type=\"application/json\" id=\"s2m-body\">",
            "</script>",
        ))
        .unwrap();
        let want = BodyMesh::for_skeleton(&sk);
        let len = |k: &str| body[k].as_array().map(Vec::len);
        let nv = want.vertex_count();
        assert_eq!(
            [
                len("positions"),
                len("normals"),
                len("colors"),
                len("joints"),
                len("indices")
            ],
            [
                Some(3 * nv),
                Some(3 * nv),
                Some(3 * nv),
                Some(nv),
                Some(want.indices.len())
            ]
        );
        // Positions to 0.1 mm, the rest as they are.
        for (got, want) in body["positions"]
            .as_array()
            .unwrap()
            .iter()
            .zip(want.positions.iter().flatten())
        {
            assert!((got.as_f64().unwrap() - f64::from(*want)).abs() <= 0.5e-4 + 1e-9);
        }
        assert_eq!(body["indices"], serde_json::json!(want.indices));
        assert_eq!(body["joints"], serde_json::json!(want.joints));
    }

    /// With `S2M_EXPORT_SAMPLES_DIR` set, writes `rest.html` (the default skeleton at rest:
    /// zero motion, so the relaxed hands) and `sway.html` there, for looking at by hand.
    #[test]
    fn sample_pages() {
        let Some(dir) = std::env::var_os("S2M_EXPORT_SAMPLES_DIR").map(std::path::PathBuf::from) else {
            return;
        };
        let sk = crate::export::Skeleton::default_smplx_like();
        let frames = 90;
        let sway = ndarray::Array2::from_shape_fn((frames, crate::export::MOTION_DIM), |(f, c)| {
            0.3 * (2.0 * std::f32::consts::PI * f as f32 / 30.0 + 0.37 * c as f32).sin()
        });
        for (name, m) in [("rest", ndarray::Array2::zeros((frames, 129))), ("sway", sway)] {
            let json = crate::export::json::to_json_string(m.view(), 30, &sk).unwrap();
            let page = html_page(&json, &tone(16_000 * frames / 30), name).unwrap();
            std::fs::write(dir.join(format!("{name}.html")), page).unwrap();
        }
    }

    #[test]
    fn bad_motion_and_audio_are_refused() {
        let good: serde_json::Value = serde_json::from_str(&motion(4)).unwrap();
        let edit = |f: &dyn Fn(&mut serde_json::Value)| {
            let mut v = good.clone();
            f(&mut v);
            html_page(&v.to_string(), &[], "bad").unwrap_err().to_string()
        };
        assert!(edit(&|v| v["format"] = "bvh".into()).contains("format"));
        assert!(edit(&|v| v["version"] = 2.into()).contains("version"));
        assert!(edit(&|v| v["fps"] = 0.into()).contains("fps"));
        assert!(edit(&|v| v["frames"] = 5.into()).contains("frames is 5"));
        assert!(edit(&|v| v["parents"] = serde_json::json!([-1, 2, 1])).contains("joint 1"));
        assert!(edit(&|v| v["offsets"] = serde_json::json!([[0, 0, 0]])).contains("offsets"));
        assert!(edit(&|v| v["quaternions"][3] = serde_json::json!([0, 0, 0, 1])).contains("frame 3"));
        assert!(edit(&|v| v.as_object_mut().unwrap().retain(|k, _| k != "joints")).contains("joints"));
        assert!(
            html_page("{", &[], "x")
                .unwrap_err()
                .to_string()
                .contains("motion JSON")
        );

        let e = html_page(&motion(4), &[0.0, f32::NAN], "x").unwrap_err();
        assert!(matches!(e, Error::NonFinite(_)), "{e}");
    }
}
