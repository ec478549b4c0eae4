// attention.wgsl — fused multi-head self-attention core, one query row per workgroup:
// out[s, i, h] = softmax_j(q[s,i,h] · k[s,j,h] · scale) · v[s,j,h], scale = 1/sqrt(head_dim)
// (nn.MultiheadAttention before out_proj), optionally banded: with window > 0, tokens i, j > 0
// (motion frames; token 0 is the condition token) with |i - j| > window are cut (score
// NEG_BIG, weight exactly 0), as s2m_core::ops::band_cut. Key 0 is never cut, so every row
// keeps a finite maximum. Two entry points, the same bindings and geometry:
//   main_resident — len <= MAX_RESIDENT keys (the host's choice: `Kernel::attention`): the
//     row's scores stay in workgroup memory; softmax as PyTorch computes it (max, exp, sum) with
//     two tree reductions per row in all, whatever len is.
//   main — any len: online softmax over key chunks of WG keys (running max and sum, accumulator
//     rescaled per chunk), no scores buffer; two barriers-heavy reductions per chunk.
//
// Bindings (group 0):
//   0  uniform        p   : AttentionParams { seqs, len, heads, head_dim, scale, window, _pad ×2 }
//   1  storage, read  qkv : [seqs·len, 3·d]  the in_proj output: Q | K | V column blocks,
//                           each split into `heads` contiguous head_dim-wide slices, d = heads·head_dim
//   2  storage, rw    out : [seqs·len, d]
// Overrides: WG (threads per workgroup, a power of two, default 64).
// Limits: head_dim <= MAX_HEAD_DIM (256); main_resident: len <= MAX_RESIDENT (2048).
// Dispatch: (len, heads, seqs) — workgroup (i, h, s) computes query row i of head h of sequence s.

struct AttentionParams {
    seqs: u32,
    len: u32,
    heads: u32,
    head_dim: u32,
    scale: f32,
    window: u32,
    _pad1: u32,
    _pad2: u32,
}

override WG: u32 = 64u;
const MAX_HEAD_DIM: u32 = 256u;
const NEG_BIG: f32 = -3.0e38;
const MAX_RESIDENT: u32 = 2048u;

@group(0) @binding(0) var<uniform> p: AttentionParams;
@group(0) @binding(1) var<storage, read> qkv: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

var<workgroup> q_s: array<f32, MAX_HEAD_DIM>;
var<workgroup> acc: array<f32, MAX_HEAD_DIM>;
var<workgroup> p_s: array<f32, WG>;
var<workgroup> red: array<f32, WG>;
var<workgroup> scores: array<f32, MAX_RESIDENT>;

// Where workgroup (i, h, s) reads and writes: element offsets into qkv / out.
struct Row {
    q: u32,      // this query row's Q slice
    k0: u32,     // key 0's K slice (key j: k0 + j·stride)
    v0: u32,     // key 0's V slice
    stride: u32, // one row of qkv: 3·d
    o: u32,      // this row's output slice
}

fn row_of(wid: vec3<u32>) -> Row {
    let d = p.heads * p.head_dim;
    let stride = 3u * d;
    let hoff = wid.y * p.head_dim;
    let seq0 = wid.z * p.len;
    let base = seq0 * stride + hoff;
    return Row((seq0 + wid.x) * stride + hoff, base + d, base + 2u * d, stride, (seq0 + wid.x) * d + hoff);
}

// q_s = this row's Q (call from uniform control flow: ends with a barrier).
fn load_q(r: Row, t: u32) {
    for (var c = t; c < p.head_dim; c += WG) {
        q_s[c] = qkv[r.q + c];
    }
    workgroupBarrier();
}

// Whether query row i and key j are cut by the band (both motion frames, > window apart).
fn cut(i: u32, j: u32) -> bool {
    return p.window > 0u && i > 0u && j > 0u && max(i, j) - min(i, j) > p.window;
}

// scale · (q · k_j), or NEG_BIG where the band cuts query row i off from key j
fn score(r: Row, i: u32, j: u32) -> f32 {
    if (cut(i, j)) {
        return NEG_BIG;
    }
    let koff = r.k0 + j * r.stride;
    var dot = 0.0;
    for (var c = 0u; c < p.head_dim; c++) {
        dot += q_s[c] * qkv[koff + c];
    }
    return dot * p.scale;
}

// Tree reductions of one value per thread over the workgroup, the result uniform. Call from
// uniform control flow; the caller barriers before `red` is written again.
fn reduce_max(t: u32, v: f32) -> f32 {
    red[t] = v;
    workgroupBarrier();
    for (var w = WG / 2u; w > 0u; w = w / 2u) {
        if (t < w) {
            red[t] = max(red[t], red[t + w]);
        }
        workgroupBarrier();
    }
    return red[0];
}

fn reduce_sum(t: u32, v: f32) -> f32 {
    red[t] = v;
    workgroupBarrier();
    for (var w = WG / 2u; w > 0u; w = w / 2u) {
        if (t < w) {
            red[t] = red[t] + red[t + w];
        }
        workgroupBarrier();
    }
    return red[0];
}

@compute @workgroup_size(WG, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let t = lid.x;
    let r = row_of(wid);
    for (var c = t; c < p.head_dim; c += WG) {
        acc[c] = 0.0;
    }
    load_q(r, t);

    // Online softmax. The chunk max is a tree reduction, so m (running max) is uniform across
    // the workgroup. Each thread keeps a partial sum l_t of its own keys' weights (rescaled
    // like the accumulator); the partial sums are tree-summed once at the end.
    var m = NEG_BIG;
    var l_t = 0.0;
    for (var j0 = 0u; j0 < p.len; j0 += WG) {
        let j = j0 + t;
        let cnt = min(WG, p.len - j0);
        var sc = NEG_BIG;
        if (j < p.len) {
            sc = score(r, wid.x, j);
        }
        let m_new = max(m, reduce_max(t, sc));
        let alpha = exp(m - m_new);
        var pj = 0.0;
        if (j < p.len) {
            pj = exp(sc - m_new);
        }
        p_s[t] = pj;
        l_t = l_t * alpha + pj;
        workgroupBarrier();
        let voff = r.v0 + j0 * r.stride;
        for (var c = t; c < p.head_dim; c += WG) {
            var a = acc[c] * alpha;
            for (var jj = 0u; jj < cnt; jj++) {
                a += p_s[jj] * qkv[voff + jj * r.stride + c];
            }
            acc[c] = a;
        }
        m = m_new;
        workgroupBarrier(); // p_s and red are rewritten by the next chunk
    }
    let l = reduce_sum(t, l_t);
    for (var c = t; c < p.head_dim; c += WG) {
        out[r.o + c] = acc[c] / l;
    }
}

@compute @workgroup_size(WG, 1, 1)
fn main_resident(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let t = lid.x;
    let r = row_of(wid);
    load_q(r, t);

    // Scores of keys t, t + WG, … and this thread's running max.
    var m_t = NEG_BIG;
    for (var j = t; j < p.len; j += WG) {
        let sc = score(r, wid.x, j);
        scores[j] = sc;
        m_t = max(m_t, sc);
    }
    let m = reduce_max(t, m_t);
    workgroupBarrier(); // every thread has read red[0] before it is reused

    // Weights exp(score - max) in place, and this thread's partial sum; the reduction's first
    // barrier also publishes the weights.
    var l_t = 0.0;
    for (var j = t; j < p.len; j += WG) {
        let e = exp(scores[j] - m);
        scores[j] = e;
        l_t += e;
    }
    let l = reduce_sum(t, l_t);

    // out = Σ_j w_j · v_j / l, one thread per channel.
    for (var c = t; c < p.head_dim; c += WG) {
        var a = 0.0;
        for (var j = 0u; j < p.len; j++) {
            a += scores[j] * qkv[r.v0 + j * r.stride + c];
        }
        out[r.o + c] = a / l;
    }
}
