//! The hostile-input corpus: every input file `tests/corpus/expected.tsv` names, made from
//! nothing but this code, the fixture model `tests/fixtures/model_tiny.safetensors` and the
//! small audio fixtures in `crates/s2m-core/tests/fixtures/audio/`.
//!
//! Included as a module by `crates/s2m-cli/tests/corpus.rs`, which writes the files into a
//! temporary directory and runs every row of the table on them; nothing here is committed as
//! data (the 1-hour WAV is 115 MB and exists only while its test runs).
//!
//! [`INPUTS`] maps a file name to the function that makes its bytes. A generated WAV is 16-bit
//! mono 16 kHz speech-like audio (a gliding tone, amplitude-modulated, 1 s = 16000 frames)
//! unless its name says otherwise; `good.wav` is that file, and its layout is the plain one:
//! bytes 0..12 `RIFF` header, 12..36 `fmt ` chunk (8 + 16), 36..44 `data` chunk header, 44..
//! the samples.

use std::path::PathBuf;

use s2m_core::testing::riff;

use serde_json::{Map, Value, json};

/// Where the fixtures are.
#[derive(Debug)]
pub struct Ctx {
    /// `tests/fixtures/model_tiny.safetensors`.
    pub model: PathBuf,
    /// `crates/s2m-core/tests/fixtures/audio/`.
    pub audio_fixtures: PathBuf,
}

/// Makes one input file's bytes.
pub type Make = fn(&Ctx) -> Vec<u8>;

/// Every input of the corpus: file name → bytes. A name ending in `.wav` need not hold a WAV
/// (the content decides the decoder, the name only names it).
pub const INPUTS: &[(&str, Make)] = &[
    // --- the reference file and its truncations at each header boundary -------------------
    ("good.wav", |_| good()),
    ("cut_0004.wav", |_| cut(4)),  // "RIFF" only
    ("cut_0008.wav", |_| cut(8)),  // RIFF id + size, no "WAVE"
    ("cut_0012.wav", |_| cut(12)), // RIFF header complete, no chunk
    ("cut_0020.wav", |_| cut(20)), // fmt chunk header, no body
    ("cut_0030.wav", |_| cut(30)), // inside the fmt body
    ("cut_0036.wav", |_| cut(36)), // fmt complete, no data chunk
    ("cut_0040.wav", |_| cut(40)), // "data" id without its size
    ("cut_0044.wav", |_| cut(44)), // data header complete, no sample
    ("cut_0045.wav", |_| cut(45)), // half a sample
    ("cut_half.wav", |_| cut(44 + 16000)),
    ("cut_last_byte.wav", |_| cut(44 + 32000 - 1)),
    // --- wrong chunk sizes ----------------------------------------------------------------
    ("riff_size_huge.wav", |_| patch32(good(), 4, 0xFFFF_FFFF)),
    ("riff_size_zero.wav", |_| patch32(good(), 4, 0)),
    ("fmt_size_huge.wav", |_| patch32(good(), 16, 0xFFFF_FFF0)),
    ("fmt_size_14.wav", |_| patch32(good(), 16, 14)),
    ("fmt_size_18.wav", |_| {
        // An 18-byte WAVEFORMATEX (cbSize = 0): valid, just longer.
        let mut fmt = fmt_pcm(1, 1, 16000, 16);
        fmt.extend_from_slice(&0u16.to_le_bytes());
        riff(&[(b"fmt ", fmt), (b"data", pcm16(&speech(16000, 16000, 1)))])
    }),
    ("data_size_huge.wav", |_| patch32(good(), 40, 0xFFFF_FFFE)),
    ("data_size_short.wav", |_| patch32(good(), 40, 16000)), // claims 0.5 s of the 1 s present
    ("data_size_odd.wav", |_| {
        // 32001 data bytes: half a sample at the end (then the pad byte).
        let mut data = pcm16(&speech(16000, 16000, 1));
        data.push(0x7f);
        riff(&[(b"fmt ", fmt_pcm(1, 1, 16000, 16)), (b"data", data)])
    }),
    ("data_zero.wav", |_| {
        riff(&[(b"fmt ", fmt_pcm(1, 1, 16000, 16)), (b"data", vec![])])
    }),
    ("no_fmt.wav", |_| riff(&[(b"data", pcm16(&speech(16000, 16000, 1)))])),
    ("no_data.wav", |_| {
        riff(&[
            (b"fmt ", fmt_pcm(1, 1, 16000, 16)),
            (b"LIST", b"INFOISFT\x04\0\0\0s2m\0".to_vec()),
        ])
    }),
    ("data_before_fmt.wav", |_| {
        riff(&[
            (b"data", pcm16(&speech(16000, 16000, 1))),
            (b"fmt ", fmt_pcm(1, 1, 16000, 16)),
        ])
    }),
    ("list_before_fmt.wav", |_| {
        riff(&[
            (b"LIST", b"INFOISFT\x04\0\0\0s2m\0".to_vec()),
            (b"fmt ", fmt_pcm(1, 1, 16000, 16)),
            (b"data", pcm16(&speech(16000, 16000, 1))),
        ])
    }),
    ("odd_chunk_pad.wav", |_| {
        // An unknown chunk of odd size (3 bytes + the pad byte) between fmt and data.
        riff(&[
            (b"fmt ", fmt_pcm(1, 1, 16000, 16)),
            (b"junk", b"abc".to_vec()),
            (b"data", pcm16(&speech(16000, 16000, 1))),
        ])
    }),
    ("junk_size_huge.wav", |_| {
        // An unknown chunk claiming 4 GB before the data chunk.
        let g = good();
        let mut b = g[..36].to_vec();
        b.extend_from_slice(b"junk");
        b.extend_from_slice(&0xFFFF_FFF0u32.to_le_bytes());
        b.extend_from_slice(&g[36..]);
        b
    }),
    ("fact_chunk.wav", |_| {
        // A fact chunk (4 bytes: the frame count), as some writers add to PCM files.
        riff(&[
            (b"fmt ", fmt_pcm(1, 1, 16000, 16)),
            (b"fact", 16000u32.to_le_bytes().to_vec()),
            (b"data", pcm16(&speech(16000, 16000, 1))),
        ])
    }),
    ("fact_chunk_8.wav", |_| {
        // A fact chunk of 8 bytes (longer than the 4-byte minimum, which the spec allows).
        let mut fact = 16000u32.to_le_bytes().to_vec();
        fact.extend_from_slice(&[0; 4]);
        riff(&[
            (b"fmt ", fmt_pcm(1, 1, 16000, 16)),
            (b"fact", fact),
            (b"data", pcm16(&speech(16000, 16000, 1))),
        ])
    }),
    ("list_after_data.wav", |_| {
        riff(&[
            (b"fmt ", fmt_pcm(1, 1, 16000, 16)),
            (b"data", pcm16(&speech(16000, 16000, 1))),
            (b"LIST", b"INFOISFT\x04\0\0\0s2m\0".to_vec()),
        ])
    }),
    ("rifx.wav", |_| {
        // Big-endian RIFX: the same chunks, the form id changed (sizes left little-endian).
        let mut b = good();
        b[..4].copy_from_slice(b"RIFX");
        b
    }),
    ("rf64.wav", |_| {
        // RF64 (EBU Tech 3306): sizes 0xFFFFFFFF, the real ones in a ds64 chunk.
        let data = pcm16(&speech(16000, 16000, 1));
        let mut ds64 = Vec::new();
        let riff_size = 4 + (8 + 28) + (8 + 16) + (8 + data.len() as u64);
        ds64.extend_from_slice(&riff_size.to_le_bytes());
        ds64.extend_from_slice(&(data.len() as u64).to_le_bytes());
        ds64.extend_from_slice(&16000u64.to_le_bytes());
        ds64.extend_from_slice(&0u32.to_le_bytes());
        let mut b = b"RF64\xff\xff\xff\xffWAVEds64".to_vec();
        b.extend_from_slice(&28u32.to_le_bytes());
        b.extend(ds64);
        b.extend_from_slice(b"fmt \x10\0\0\0");
        b.extend(fmt_pcm(1, 1, 16000, 16));
        b.extend_from_slice(b"data\xff\xff\xff\xff");
        b.extend(data);
        b
    }),
    ("block_align_3.wav", |_| patch16(good(), 32, 3)),
    ("byte_rate_zero.wav", |_| patch32(good(), 28, 0)),
    ("rate_zero.wav", |_| patch32(good(), 24, 0)),
    ("rate_zero_consistent.wav", |_| patch32(patch32(good(), 24, 0), 28, 0)), // rate and byte rate 0
    ("channels_zero.wav", |_| patch16(good(), 22, 0)),
    ("bits_zero.wav", |_| patch16(good(), 34, 0)),
    // --- sample encodings -----------------------------------------------------------------
    ("u8.wav", |_| wav_int(1, 16000, 8, &speech(16000, 16000, 1))),
    ("i24.wav", |_| wav_int(1, 16000, 24, &speech(16000, 16000, 1))),
    ("i32.wav", |_| wav_int(1, 16000, 32, &speech(16000, 16000, 1))),
    ("f32.wav", |_| wav_f32(1, 16000, &speech(16000, 16000, 1))),
    ("f64.wav", |_| wav_f64(1, 16000, &speech(16000, 16000, 1))),
    ("i12_in_16.wav", |_| {
        // bits_per_sample 12 in 2-byte containers (plain PCM tag): values are 16-bit words.
        let mut fmt = fmt_pcm(1, 1, 16000, 16);
        fmt[14..16].copy_from_slice(&12u16.to_le_bytes());
        riff(&[(b"fmt ", fmt), (b"data", pcm16(&speech(16000, 16000, 1)))])
    }),
    ("ext_i16_stereo.wav", |_| {
        let x = speech(16000, 16000, 2);
        riff(&[(b"fmt ", fmt_ext(2, 16000, 16, 16, 1)), (b"data", pcm16(&x))])
    }),
    ("ext_i24_in_32.wav", |_| {
        // WAVE_FORMAT_EXTENSIBLE, 32-bit containers holding 24 valid bits (left-justified).
        let x = speech(16000, 16000, 1);
        let data = x
            .iter()
            .flat_map(|&v| (((v * 8_388_607.0).round() as i32) << 8).to_le_bytes())
            .collect();
        riff(&[(b"fmt ", fmt_ext(1, 16000, 32, 24, 1)), (b"data", data)])
    }),
    ("ext_f32.wav", |_| {
        let x = speech(16000, 16000, 1);
        let data = x.iter().flat_map(|&v| (v as f32).to_le_bytes()).collect();
        riff(&[(b"fmt ", fmt_ext(1, 16000, 32, 32, 3)), (b"data", data)])
    }),
    ("ext_unknown_sub.wav", |_| {
        let x = speech(16000, 16000, 1);
        riff(&[(b"fmt ", fmt_ext(1, 16000, 16, 16, 0x1234)), (b"data", pcm16(&x))])
    }),
    ("mpeg_0x55.wav", |c| {
        // MPEG layer III in a WAV (format tag 0x55): the fixture MP3's frames as the data chunk.
        let mp3 = fixture(c, "mp3_44k1_mono.mp3");
        let mut fmt = fmt_pcm(0x55, 1, 44100, 0);
        fmt[8..10].copy_from_slice(&1u16.to_le_bytes()); // block align 1
        fmt[4..8].copy_from_slice(&12000u32.to_le_bytes()); // 96 kbit/s
        riff(&[(b"fmt ", fmt), (b"data", mp3)])
    }),
    ("tag_0x1234.wav", |_| {
        riff(&[
            (b"fmt ", fmt_pcm(0x1234, 1, 16000, 16)),
            (b"data", pcm16(&speech(16000, 16000, 1))),
        ])
    }),
    ("alaw.wav", |c| fixture(c, "wav_alaw_16k.wav")),
    ("ms_adpcm_cut.wav", |c| half(fixture(c, "wav_ms_adpcm_16k.wav"))),
    ("ima_adpcm_cut.wav", |c| half(fixture(c, "wav_ima_adpcm_16k.wav"))),
    ("f64_nan.wav", |_| {
        let mut x = speech(16000, 16000, 1);
        x[100] = f64::NAN;
        wav_f64(1, 16000, &x)
    }),
    // --- channels ---------------------------------------------------------------------------
    ("ch2.wav", |_| wav_int(2, 16000, 16, &speech(16000, 16000, 2))),
    ("ch3.wav", |_| wav_int(3, 16000, 16, &speech(16000, 16000, 3))),
    ("ch4.wav", |_| wav_int(4, 16000, 16, &speech(16000, 16000, 4))),
    ("ch5.wav", |_| wav_int(5, 16000, 16, &speech(16000, 16000, 5))),
    ("ch6.wav", |_| wav_int(6, 16000, 16, &speech(16000, 16000, 6))),
    ("ch7.wav", |_| wav_int(7, 16000, 16, &speech(16000, 16000, 7))),
    ("ch8.wav", |_| wav_int(8, 16000, 16, &speech(16000, 16000, 8))),
    ("ch8_f32_48k.wav", |_| wav_f32(8, 48000, &speech(48000, 48000, 8))),
    // --- sample rates (1 s each) ------------------------------------------------------------
    ("rate_8000.wav", |_| wav_int(1, 8000, 16, &speech(8000, 8000, 1))),
    ("rate_11025.wav", |_| wav_int(1, 11025, 16, &speech(11025, 11025, 1))),
    ("rate_22050.wav", |_| wav_int(1, 22050, 16, &speech(22050, 22050, 1))),
    ("rate_44100.wav", |_| wav_int(1, 44100, 16, &speech(44100, 44100, 1))),
    ("rate_48000.wav", |_| wav_int(1, 48000, 16, &speech(48000, 48000, 1))),
    ("rate_96000.wav", |_| wav_int(1, 96000, 16, &speech(96000, 96000, 1))),
    ("rate_44101.wav", |_| wav_int(1, 44101, 16, &speech(44101, 44101, 1))), // reduces to 44101:16000
    ("rate_max.wav", |_| {
        // 4294967295 Hz, 8-bit mono (byte rate = rate), 0.1 ms of audio.
        let x = speech(430_000, 4_294_967_295, 1);
        wav_int(1, 4_294_967_295, 8, &x)
    }),
    ("ch_65535.wav", |_| {
        // 65535 channels of 8-bit audio at 1 kHz, 0.1 s.
        wav_int(65535, 1000, 8, &speech(100, 1000, 65535))
    }),
    ("rate_96000_i24_stereo.wav", |_| {
        wav_int(2, 96000, 24, &speech(96000, 96000, 2))
    }),
    // --- sample values ----------------------------------------------------------------------
    ("f32_nan.wav", |_| with_value(f64::NAN)),
    ("f32_inf.wav", |_| with_value(f64::INFINITY)),
    ("f32_neg_inf.wav", |_| with_value(f64::NEG_INFINITY)),
    ("f32_denormal.wav", |_| {
        // Every sample subnormal (±1e-40): finite, effectively silent.
        let x: Vec<f64> = (0..16000).map(|i| if i % 2 == 0 { 1e-40 } else { -1e-40 }).collect();
        wav_f32(1, 16000, &x)
    }),
    ("f32_denormal_mix.wav", |_| {
        // Speech with every third sample replaced by the smallest subnormal.
        let mut x = speech(16000, 16000, 1);
        for v in x.iter_mut().step_by(3) {
            *v = f64::from(f32::from_bits(1));
        }
        wav_f32(1, 16000, &x)
    }),
    ("f32_over_range.wav", |_| {
        // Floats beyond [-1, 1] (±4 peaks): stored as they are, not clipped.
        let x: Vec<f64> = speech(16000, 16000, 1).iter().map(|v| v * 13.0).collect();
        wav_f32(1, 16000, &x)
    }),
    ("f32_max.wav", |_| {
        // ±f32::MAX alternating: finite, but ×2^15 in the fbank's power spectrum overflows f32.
        let x: Vec<f64> = (0..16000)
            .map(|i| if i % 2 == 0 { 1.0 } else { -1.0 } * f64::from(f32::MAX))
            .collect();
        wav_f32(1, 16000, &x)
    }),
    ("i16_clipped.wav", |_| {
        // Full-scale square wave at 200 Hz: +32767 / -32768.
        let x: Vec<f64> = (0..16000).map(|i| if (i / 40) % 2 == 0 { 1.0 } else { -1.0 }).collect();
        wav_int(1, 16000, 16, &x)
    }),
    ("i32_clipped.wav", |_| {
        let x: Vec<f64> = (0..16000).map(|i| if (i / 40) % 2 == 0 { 1.0 } else { -1.0 }).collect();
        wav_int(1, 16000, 32, &x)
    }),
    ("silence.wav", |_| wav_int(1, 16000, 16, &[0.0; 16000])),
    ("dc.wav", |_| wav_int(1, 16000, 16, &[0.5; 16000])),
    ("short_1.wav", |_| wav_int(1, 16000, 16, &speech(1, 16000, 1))),
    ("short_399.wav", |_| wav_int(1, 16000, 16, &speech(399, 16000, 1))),
    ("short_400.wav", |_| wav_int(1, 16000, 16, &speech(400, 16000, 1))),
    ("short_534.wav", |_| wav_int(1, 16000, 16, &speech(534, 16000, 1))),
    // --- lengths ----------------------------------------------------------------------------
    ("good_3s.wav", |_| wav_int(1, 16000, 16, &speech(48000, 16000, 1))), // longer than a window
    ("claims_1h.wav", |_| {
        // The header claims 1 hour (57.6 M samples), the file holds 1 s.
        patch32(good(), 40, 3600 * 16000 * 2)
    }),
    ("hour.wav", |_| {
        // A real hour of 16-bit 16 kHz mono (115 MB): one minute of speech repeated.
        let minute = pcm16(&speech(60 * 16000, 16000, 1));
        let mut data = Vec::with_capacity(minute.len() * 60);
        for _ in 0..60 {
            data.extend_from_slice(&minute);
        }
        riff(&[(b"fmt ", fmt_pcm(1, 1, 16000, 16)), (b"data", data)])
    }),
    // --- not audio --------------------------------------------------------------------------
    ("text.wav", |_| b"these are my meeting notes, not a WAV file\n".to_vec()),
    ("empty.wav", |_| vec![]),
    ("zeros.wav", |_| vec![0; 4096]),
    ("random.wav", |_| noise_bytes(4096, 1)),
    ("riff_avi.wav", |_| {
        let mut b = b"RIFF\x00\x10\x00\x00AVI LIST\x04\x00\x00\x00hdrl".to_vec();
        b.extend(noise_bytes(4096, 2));
        b
    }),
    ("png.wav", |_| {
        let mut b = b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR".to_vec();
        b.extend(noise_bytes(2048, 3));
        b
    }),
    // --- the content decides, not the name --------------------------------------------------
    ("mp3_named.wav", |c| fixture(c, "mp3_44k1_mono.mp3")),
    ("wav_named.mp3", |_| good()),
    ("flac_named.ogg", |c| fixture(c, "flac24_48k_mono.flac")),
    // --- FLAC, MP3, Ogg Vorbis --------------------------------------------------------------
    ("ok.flac", |c| fixture(c, "flac16_44k1_stereo.flac")),
    ("ok24.flac", |c| fixture(c, "flac24_48k_mono.flac")),
    ("cut_half.flac", |c| half(fixture(c, "flac16_44k1_stereo.flac"))),
    ("cut_head.flac", |c| {
        fixture(c, "flac16_44k1_stereo.flac")[..30].to_vec()
    }),
    ("magic_only.flac", |_| b"fLaC".to_vec()),
    ("garbage_body.flac", |c| {
        garbage_after(fixture(c, "flac16_44k1_stereo.flac"), 8192, 4)
    }),
    ("ok.mp3", |c| fixture(c, "mp3_44k1_mono.mp3")),
    ("ok_stereo.mp3", |c| fixture(c, "mp3_44k1_stereo.mp3")),
    ("cut_half.mp3", |c| half(fixture(c, "mp3_44k1_stereo.mp3"))),
    ("cut_head.mp3", |c| fixture(c, "mp3_44k1_stereo.mp3")[..100].to_vec()),
    ("garbage.mp3", |_| {
        // An ID3v2 tag (10-byte header, 16 bytes of tag) followed by random bytes.
        let mut b = b"ID3\x04\x00\x00\x00\x00\x00\x10".to_vec();
        b.extend_from_slice(&[0; 16]);
        b.extend(noise_bytes(8192, 5));
        b
    }),
    ("ok.ogg", |c| fixture(c, "vorbis_48k_stereo.ogg")),
    ("ok22.ogg", |c| fixture(c, "vorbis_22k05_mono.ogg")),
    ("cut_half.ogg", |c| half(fixture(c, "vorbis_48k_stereo.ogg"))),
    ("cut_90.ogg", |c| {
        let b = fixture(c, "vorbis_48k_stereo.ogg");
        b[..b.len() * 9 / 10].to_vec()
    }),
    ("cut_head.ogg", |c| fixture(c, "vorbis_48k_stereo.ogg")[..58].to_vec()),
    ("garbage_body.ogg", |c| {
        garbage_after(fixture(c, "vorbis_48k_stereo.ogg"), 4096, 6)
    }),
    // --- model files (the tiny fixture model, edited) ---------------------------------------
    ("missing_tensor.safetensors", |c| {
        let mut m = St::parse(&std::fs::read(&c.model).unwrap());
        m.tensors.retain(|t| t.key != "denoiser.embed_prosody.bias");
        m.bytes()
    }),
    ("extra_tensor.safetensors", |c| {
        let mut m = St::parse(&std::fs::read(&c.model).unwrap());
        m.tensors.push(Tensor {
            key: "denoiser.extra.weight".into(),
            dtype: "F32".into(),
            shape: vec![2],
            data: vec![0; 8],
        });
        m.bytes()
    }),
    ("misshaped.safetensors", |c| {
        // [32] → [16, 2]: the same bytes, another shape.
        model_tensor(c, "denoiser.embed_prosody.bias", |t| t.shape = vec![16, 2])
    }),
    ("mistyped.safetensors", |c| {
        // F32 → I32: the same bytes read as integers.
        model_tensor(c, "denoiser.embed_prosody.bias", |t| t.dtype = "I32".into())
    }),
    ("f64_tensor.safetensors", |c| {
        model_tensor(c, "denoiser.embed_prosody.bias", |t| {
            t.dtype = "F64".into();
            t.data = t
                .data
                .chunks_exact(4)
                .flat_map(|b| f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])).to_le_bytes())
                .collect();
        })
    }),
    ("bf16.safetensors", |c| {
        // Every tensor as bfloat16 (a supported dtype): a valid model.
        let mut m = St::parse(&std::fs::read(&c.model).unwrap());
        for t in &mut m.tensors {
            t.dtype = "BF16".into();
            t.data = t
                .data
                .chunks_exact(4)
                .flat_map(|b| {
                    let x = u32::from_le_bytes([b[0], b[1], b[2], b[3]]);
                    // round to nearest even
                    (((x + 0x7FFF + ((x >> 16) & 1)) >> 16) as u16).to_le_bytes()
                })
                .collect();
        }
        m.bytes()
    }),
    ("nan_weight.safetensors", |c| {
        model_tensor(c, "denoiser.seqTransEncoder.layers.1.linear2.weight", |t| {
            t.data[40..44].copy_from_slice(&f32::NAN.to_le_bytes())
        })
    }),
    ("inf_weight.safetensors", |c| {
        model_tensor(c, "prosody_encoder.mfa.norm.weight", |t| {
            t.data[..4].copy_from_slice(&f32::NEG_INFINITY.to_le_bytes())
        })
    }),
    ("cut_body.safetensors", |c| {
        let b = std::fs::read(&c.model).unwrap();
        b[..b.len() - 100].to_vec()
    }),
    ("cut_header.safetensors", |c| {
        std::fs::read(&c.model).unwrap()[..1000].to_vec()
    }),
    ("cut_8.safetensors", |c| std::fs::read(&c.model).unwrap()[..8].to_vec()),
    ("offsets_past_end.safetensors", |c| {
        // The last tensor's end offset moved 4 KiB past the end of the file.
        let b = std::fs::read(&c.model).unwrap();
        let (mut h, body) = raw_header(&b);
        let last = h
            .iter_mut()
            .filter(|(k, _)| *k != "__metadata__")
            .max_by_key(|(_, v)| v["data_offsets"][1].as_u64().unwrap())
            .unwrap()
            .1;
        let end = last["data_offsets"][1].as_u64().unwrap();
        last["data_offsets"][1] = json!(end + 4096);
        raw_file(&h, body)
    }),
    ("offsets_overlap.safetensors", |c| {
        // The first tensor's data also claimed by the second (offsets not contiguous).
        let b = std::fs::read(&c.model).unwrap();
        let (mut h, body) = raw_header(&b);
        let second = h
            .iter_mut()
            .find(|(_, v)| v.get("data_offsets").is_some_and(|o| o[0] == 128))
            .unwrap()
            .1;
        second["data_offsets"] = json!([0, 2048]);
        raw_file(&h, body)
    }),
    ("header_len_huge.safetensors", |c| {
        let mut b = std::fs::read(&c.model).unwrap();
        b[..8].copy_from_slice(&u64::MAX.to_le_bytes());
        b
    }),
    ("header_len_1tb.safetensors", |c| {
        let mut b = std::fs::read(&c.model).unwrap();
        b[..8].copy_from_slice(&(1u64 << 40).to_le_bytes());
        b
    }),
    ("header_len_zero.safetensors", |c| {
        let mut b = std::fs::read(&c.model).unwrap();
        b[..8].copy_from_slice(&0u64.to_le_bytes());
        b
    }),
    ("header_not_json.safetensors", |_| {
        let h = b"this is not json at all!";
        let mut b = (h.len() as u64).to_le_bytes().to_vec();
        b.extend_from_slice(h);
        b.extend_from_slice(&[0; 64]);
        b
    }),
    ("meta_ff_size.safetensors", |c| {
        model_config(c, |cfg| cfg["denoiser"]["ff_size"] = json!(128))
    }),
    ("meta_layers_more.safetensors", |c| {
        model_config(c, |cfg| cfg["denoiser"]["num_layers"] = json!(3))
    }),
    ("meta_layers_fewer.safetensors", |c| {
        model_config(c, |cfg| cfg["denoiser"]["num_layers"] = json!(1))
    }),
    ("meta_prosody_dim.safetensors", |c| {
        model_config(c, |cfg| cfg["denoiser"]["prosody_dim"] = json!(8))
    }),
    ("meta_motion_dim.safetensors", |c| {
        model_config(c, |cfg| cfg["motion"]["dim"] = json!(130))
    }),
    ("meta_max_frames_zero.safetensors", |c| {
        model_config(c, |cfg| cfg["motion"]["max_frames"] = json!(0))
    }),
    ("meta_unknown_field.safetensors", |c| {
        model_config(c, |cfg| cfg["denoiser"]["flavour"] = json!("x"))
    }),
    ("meta_latent_huge.safetensors", |c| {
        model_config(c, |cfg| cfg["denoiser"]["latent_dim"] = json!(1u64 << 40))
    }),
    ("meta_kernel_huge.safetensors", |c| {
        // kernel 2^62 + 1 with dilation 3: the padding d·(k-1)/2 overflows usize.
        model_config(c, |cfg| {
            cfg["prosody_encoder"]["kernel_sizes"][2] = json!((1u64 << 62) + 1)
        })
    }),
    ("meta_dilation_huge.safetensors", |c| {
        // dilation 2^63 with kernel 3: weights' shapes are unaffected; the padding overflows.
        model_config(c, |cfg| cfg["prosody_encoder"]["dilations"][1] = json!(1u64 << 63))
    }),
    ("meta_dilation_big.safetensors", |c| {
        // dilation 2^40: the padding fits in usize, the conv's frame offsets are 2^41.
        model_config(c, |cfg| cfg["prosody_encoder"]["dilations"][1] = json!(1u64 << 40))
    }),
    ("meta_fps_huge.safetensors", |c| {
        model_config(c, |cfg| cfg["motion"]["fps"] = json!(u32::MAX))
    }),
    ("meta_guidance_huge.safetensors", |c| {
        model_config(c, |cfg| cfg["diffusion"]["guidance_scale"] = json!(3.0e38))
    }),
    ("meta_cosine_s_huge.safetensors", |c| {
        model_config(c, |cfg| cfg["diffusion"]["cosine_s"] = json!(1.0e300))
    }),
    ("motion_std_huge.safetensors", |c| {
        // motion = x0 · std + mean with std = 3e38: overflows to infinity.
        model_tensor(c, "motion_std", |t| {
            for v in t.data.chunks_exact_mut(4) {
                v.copy_from_slice(&3.0e38f32.to_le_bytes());
            }
        })
    }),
    ("shape_overflow.safetensors", |c| {
        // A shape whose element count overflows u64, over the tensor's real 128 bytes.
        let b = std::fs::read(&c.model).unwrap();
        let (mut h, body) = raw_header(&b);
        h["denoiser.embed_prosody.bias"]["shape"] = json!([1u64 << 62, 1u64 << 62]);
        raw_file(&h, body)
    }),
    ("version_2.safetensors", |c| {
        let mut m = St::parse(&std::fs::read(&c.model).unwrap());
        m.meta.insert("format_version".into(), json!("2"));
        m.bytes()
    }),
    ("version_mismatch.safetensors", |c| {
        model_config(c, |cfg| cfg["format_version"] = json!(2))
    }),
    ("no_metadata.safetensors", |c| {
        let mut m = St::parse(&std::fs::read(&c.model).unwrap());
        m.meta.clear();
        m.bytes()
    }),
    ("format_gguf.safetensors", |c| {
        let mut m = St::parse(&std::fs::read(&c.model).unwrap());
        m.meta.insert("format".into(), json!("gguf"));
        m.bytes()
    }),
    ("config_not_json.safetensors", |c| {
        let mut m = St::parse(&std::fs::read(&c.model).unwrap());
        m.meta.insert("config".into(), json!("{\"format_version\": 1, "));
        m.bytes()
    }),
    ("text.safetensors", |_| b"not a model, just text\n".to_vec()),
    ("empty.safetensors", |_| vec![]),
    ("wav_as_model.safetensors", |_| good()),
];

// --- audio ----------------------------------------------------------------------------------

/// `n` frames of `channels`-channel speech-like audio at `rate` Hz, interleaved, in [-0.45, 0.45]:
/// a tone gliding around 140 Hz with harmonics, amplitude-modulated at 3 Hz (syllables); each
/// channel a little different.
fn speech(n: usize, rate: u32, channels: usize) -> Vec<f64> {
    let mut out = Vec::with_capacity(n * channels);
    for i in 0..n {
        let t = i as f64 / f64::from(rate);
        for c in 0..channels {
            let f0 = 140.0 + 10.0 * c as f64 + 40.0 * (2.1 * t).sin();
            let phase = 2.0 * std::f64::consts::PI * f0 * t;
            let voice = phase.sin() + 0.5 * (2.0 * phase).sin() + 0.25 * (3.0 * phase).sin();
            let envelope = 0.5 + 0.5 * (2.0 * std::f64::consts::PI * 3.0 * t + c as f64).sin();
            out.push(0.25 * voice * envelope);
        }
    }
    out
}

/// The reference file: 1 s of 16-bit 16 kHz mono speech.
fn good() -> Vec<u8> {
    wav_int(1, 16000, 16, &speech(16000, 16000, 1))
}

/// `good.wav`'s first `n` bytes.
fn cut(n: usize) -> Vec<u8> {
    good()[..n].to_vec()
}

fn half(b: Vec<u8>) -> Vec<u8> {
    b[..b.len() / 2].to_vec()
}

fn patch32(mut b: Vec<u8>, at: usize, v: u32) -> Vec<u8> {
    b[at..at + 4].copy_from_slice(&v.to_le_bytes());
    b
}

fn patch16(mut b: Vec<u8>, at: usize, v: u16) -> Vec<u8> {
    b[at..at + 2].copy_from_slice(&v.to_le_bytes());
    b
}

/// A 16-byte fmt chunk body (WAVEFORMAT + bits).
fn fmt_pcm(tag: u16, channels: u16, rate: u32, bits: u16) -> Vec<u8> {
    let align = channels * bits.div_ceil(8);
    let mut f = Vec::new();
    f.extend_from_slice(&tag.to_le_bytes());
    f.extend_from_slice(&channels.to_le_bytes());
    f.extend_from_slice(&rate.to_le_bytes());
    f.extend_from_slice(&(rate * u32::from(align)).to_le_bytes());
    f.extend_from_slice(&align.to_le_bytes());
    f.extend_from_slice(&bits.to_le_bytes());
    f
}

/// A 40-byte WAVE_FORMAT_EXTENSIBLE fmt chunk body: `container` bits per sample, `valid` bits,
/// sub-format `sub` (1 PCM, 3 float) in the standard GUID.
fn fmt_ext(channels: u16, rate: u32, container: u16, valid: u16, sub: u16) -> Vec<u8> {
    let mut f = fmt_pcm(0xFFFE, channels, rate, container);
    f.extend_from_slice(&22u16.to_le_bytes());
    f.extend_from_slice(&valid.to_le_bytes());
    let mask: u32 = (1u32 << channels) - 1;
    f.extend_from_slice(&mask.to_le_bytes());
    f.extend_from_slice(&sub.to_le_bytes());
    f.extend_from_slice(b"\x00\x00\x00\x00\x10\x00\x80\x00\x00\xAA\x00\x38\x9B\x71");
    f
}

/// Interleaved samples in [-1, 1] as 16-bit PCM (clamped, full scale ±32767/-32768).
fn pcm16(x: &[f64]) -> Vec<u8> {
    x.iter()
        .flat_map(|&v| ((v * 32768.0).round().clamp(-32768.0, 32767.0) as i16).to_le_bytes())
        .collect()
}

/// An integer PCM WAV (plain format tag 1) of 8 (unsigned), 16, 24 or 32 bits.
fn wav_int(channels: u16, rate: u32, bits: u16, x: &[f64]) -> Vec<u8> {
    let full = f64::from(1u32 << (bits - 1));
    let q = |v: f64| (v * full).round().clamp(-full, full - 1.0) as i64;
    let data: Vec<u8> = match bits {
        8 => x.iter().map(|&v| (q(v) + 128) as u8).collect(),
        16 => pcm16(x),
        24 => x.iter().flat_map(|&v| q(v).to_le_bytes()[..3].to_vec()).collect(),
        32 => x.iter().flat_map(|&v| (q(v) as i32).to_le_bytes()).collect(),
        _ => unreachable!("bits"),
    };
    riff(&[(b"fmt ", fmt_pcm(1, channels, rate, bits)), (b"data", data)])
}

/// A 32-bit float WAV (format tag 3).
fn wav_f32(channels: u16, rate: u32, x: &[f64]) -> Vec<u8> {
    let data = x.iter().flat_map(|&v| (v as f32).to_le_bytes()).collect();
    riff(&[(b"fmt ", fmt_pcm(3, channels, rate, 32)), (b"data", data)])
}

/// A 64-bit float WAV (format tag 3, 64 bits: symphonia's).
fn wav_f64(channels: u16, rate: u32, x: &[f64]) -> Vec<u8> {
    let data = x.iter().flat_map(|&v| v.to_le_bytes()).collect();
    riff(&[(b"fmt ", fmt_pcm(3, channels, rate, 64)), (b"data", data)])
}

/// 1 s of 32-bit float speech with sample 1234 set to `v`.
fn with_value(v: f64) -> Vec<u8> {
    let mut x = speech(16000, 16000, 1);
    x[1234] = v;
    wav_f32(1, 16000, &x)
}

/// Deterministic pseudo-random bytes (an LCG's high bits).
fn noise_bytes(n: usize, seed: u64) -> Vec<u8> {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (s >> 56) as u8
        })
        .collect()
}

/// The first `keep` bytes of `b`, then random bytes to the original length.
fn garbage_after(b: Vec<u8>, keep: usize, seed: u64) -> Vec<u8> {
    let mut out = b[..keep].to_vec();
    out.extend(noise_bytes(b.len() - keep, seed));
    out
}

fn fixture(c: &Ctx, name: &str) -> Vec<u8> {
    let p = c.audio_fixtures.join(name);
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

// --- safetensors ----------------------------------------------------------------------------

/// One tensor of a safetensors file.
#[derive(Debug)]
struct Tensor {
    key: String,
    dtype: String,
    shape: Vec<usize>,
    data: Vec<u8>,
}

/// A safetensors file taken apart: metadata and tensors in file order, written back with
/// contiguous offsets.
#[derive(Debug)]
struct St {
    meta: Map<String, Value>,
    tensors: Vec<Tensor>,
}

/// The JSON header and the data section of a safetensors file.
fn raw_header(b: &[u8]) -> (Map<String, Value>, &[u8]) {
    let n = u64::from_le_bytes(b[..8].try_into().unwrap()) as usize;
    let h: Map<String, Value> = serde_json::from_slice(&b[8..8 + n]).unwrap();
    (h, &b[8 + n..])
}

/// A safetensors file from a header and a data section (the header padded to 8 bytes).
fn raw_file(h: &Map<String, Value>, body: &[u8]) -> Vec<u8> {
    let mut json = serde_json::to_string(h).unwrap().into_bytes();
    while !json.len().is_multiple_of(8) {
        json.push(b' ');
    }
    let mut b = (json.len() as u64).to_le_bytes().to_vec();
    b.extend(json);
    b.extend_from_slice(body);
    b
}

impl St {
    fn parse(b: &[u8]) -> Self {
        let (mut h, body) = raw_header(b);
        let meta = match h.remove("__metadata__") {
            Some(Value::Object(m)) => m,
            _ => Map::new(),
        };
        let mut tensors: Vec<(u64, Tensor)> = h
            .into_iter()
            .map(|(key, v)| {
                let o = &v["data_offsets"];
                let (s, e) = (o[0].as_u64().unwrap(), o[1].as_u64().unwrap());
                let t = Tensor {
                    key,
                    dtype: v["dtype"].as_str().unwrap().to_owned(),
                    shape: serde_json::from_value(v["shape"].clone()).unwrap(),
                    data: body[s as usize..e as usize].to_vec(),
                };
                (s, t)
            })
            .collect();
        tensors.sort_by_key(|(s, _)| *s);
        Self {
            meta,
            tensors: tensors.into_iter().map(|(_, t)| t).collect(),
        }
    }

    fn bytes(&self) -> Vec<u8> {
        let mut h = Map::new();
        if !self.meta.is_empty() {
            h.insert("__metadata__".into(), Value::Object(self.meta.clone()));
        }
        let mut body = Vec::new();
        for t in &self.tensors {
            let start = body.len();
            body.extend_from_slice(&t.data);
            h.insert(
                t.key.clone(),
                json!({"dtype": t.dtype, "shape": t.shape, "data_offsets": [start, body.len()]}),
            );
        }
        raw_file(&h, &body)
    }
}

/// The fixture model with one tensor edited.
fn model_tensor(c: &Ctx, key: &str, edit: impl FnOnce(&mut Tensor)) -> Vec<u8> {
    let mut m = St::parse(&std::fs::read(&c.model).unwrap());
    let t = m
        .tensors
        .iter_mut()
        .find(|t| t.key == key)
        .unwrap_or_else(|| panic!("no tensor {key}"));
    edit(t);
    m.bytes()
}

/// The fixture model with its `config` metadata edited.
fn model_config(c: &Ctx, edit: impl FnOnce(&mut Value)) -> Vec<u8> {
    let mut m = St::parse(&std::fs::read(&c.model).unwrap());
    let mut cfg: Value = serde_json::from_str(m.meta["config"].as_str().unwrap()).unwrap();
    edit(&mut cfg);
    m.meta.insert("config".into(), Value::String(cfg.to_string()));
    m.bytes()
}
