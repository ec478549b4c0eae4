//! Audio front end: WAV decode → mono f32 → 16 kHz → Kaldi fbank → gcmvn.
