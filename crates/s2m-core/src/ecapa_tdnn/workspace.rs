//! The fast forward's buffers, kept between calls.

/// Buffers of the fast forward, reused between calls (they grow, never shrink).
#[derive(Default)]
pub struct EcapaWorkspace {
    /// im2col columns, one `[in·k, block]` slab per frame block.
    pub(super) cols: Vec<f32>,
    /// `blocks.0` output `[channels[0], F]`.
    pub(super) h0: Vec<f32>,
    /// The SE-Res2Net outputs, concatenated over channels: `[Σ channels[1..n-1], F]`.
    pub(super) cat: Vec<f32>,
    /// `tdnn1` output, overwritten chunk by chunk with the Res2Net output `[C, F]`.
    pub(super) mid: Vec<f32>,
    /// `x_i + y_{i-1}` of one Res2Net chunk `[C/scale, F]`.
    pub(super) sum: Vec<f32>,
    /// The `shortcut` conv's output `[C, F]` (only when in ≠ out).
    pub(super) short: Vec<f32>,
    /// `mfa` output `[C, F]`. (The pooling's attention hidden `[attention_channels, F]` reuses
    /// `h0`, its logits and weights `[C, F]` reuse `cat`: both are dead by then.)
    pub(super) mfa: Vec<f32>,
    /// LayerNorm statistics, `2·block` per frame block.
    pub(super) stats: Vec<f64>,
}

impl EcapaWorkspace {
    /// Empty buffers (sized by the first forward).
    pub fn new() -> Self {
        Self::default()
    }

    /// Bytes held by the buffers.
    pub fn bytes(&self) -> usize {
        let f32s = self.cols.capacity()
            + self.h0.capacity()
            + self.cat.capacity()
            + self.mid.capacity()
            + self.sum.capacity()
            + self.short.capacity()
            + self.mfa.capacity();
        4 * f32s + 8 * self.stats.capacity()
    }
}

impl std::fmt::Debug for EcapaWorkspace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EcapaWorkspace")
            .field("bytes", &self.bytes())
            .finish_non_exhaustive()
    }
}

/// `v` holding exactly `n` values (allocating only when it has to grow past its capacity).
pub(super) fn fit<T: Copy + Default>(v: &mut Vec<T>, n: usize) -> &mut [T] {
    v.resize(n, T::default());
    &mut v[..]
}
