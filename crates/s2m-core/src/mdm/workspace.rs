//! The fast forward's buffers, kept between calls.

/// Activation buffers of [`Mdm::forward_into`](super::Mdm::forward_into), reused between calls
/// (they grow to the largest B·(N+1) seen and never shrink). Sized per call; nothing in them
/// carries over.
#[derive(Clone, Default)]
pub struct Workspace {
    /// `Xᵀ [d, B·L]` (L = N + 1), updated in place layer by layer.
    pub(super) x: Vec<f32>,
    /// `[3d, B·L]`: Qᵀ, Kᵀ, Vᵀ.
    pub(super) qkv: Vec<f32>,
    /// `[d, B·L]`: attention output before `out_proj`.
    pub(super) attn: Vec<f32>,
    /// `[ff, B·L]`: the feed-forward hidden layer.
    pub(super) hidden: Vec<f32>,
    /// `[B, heads, L, q]`: attention probabilities (keys × queries) of each (sequence, head),
    /// q ≤ 512 queries at a time.
    pub(super) scores: Vec<f32>,
    /// `[B, heads, q]` column maxima, and `[B, heads, q]` column sums, of `scores`.
    pub(super) col_max: Vec<f32>,
    pub(super) col_sum: Vec<f64>,
    /// `[2, B·L]` LayerNorm statistics (per token block).
    pub(super) norm_stats: Vec<f64>,
    /// `[d]` time-MLP hidden, `[d]` time embedding, `[B, d]` condition tokens.
    pub(super) small: Vec<f32>,
}

impl Workspace {
    /// Empty buffers (they are sized by the first forward).
    pub fn new() -> Self {
        Self::default()
    }

    /// Bytes held by the buffers.
    pub fn bytes(&self) -> usize {
        let f32s = self.x.capacity()
            + self.qkv.capacity()
            + self.attn.capacity()
            + self.hidden.capacity()
            + self.scores.capacity()
            + self.col_max.capacity()
            + self.small.capacity();
        4 * f32s + 8 * (self.col_sum.capacity() + self.norm_stats.capacity())
    }
}

impl std::fmt::Debug for Workspace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Workspace")
            .field("bytes", &self.bytes())
            .finish_non_exhaustive()
    }
}

/// `v` holding exactly `n` values (allocating only when it has to grow past its capacity).
pub(super) fn fit<T: Copy + Default>(v: &mut Vec<T>, n: usize) -> &mut [T] {
    v.resize(n, T::default());
    &mut v[..]
}
