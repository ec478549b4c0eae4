// layernorm.wgsl — post-norm residual: a = LayerNorm(a + r) · gamma + beta, in place on a
// (nn.TransformerEncoderLayer's norm1/norm2 with the sub-layer output r). Population
// variance, two-pass (mean, then mean of squared deviations) in f32, 1/sqrt(var + eps).
//
// Bindings (group 0):
//   0  uniform        p     : LayerNormParams { rows, d, eps, _pad }
//   1  storage, rw    a     : [rows, d]  residual stream, overwritten with the result
//   2  storage, read  r     : [rows, d]  sub-layer output added before normalising
//   3  storage, read  gamma : [d]
//   4  storage, read  beta  : [d]
// Overrides: WG (threads per workgroup, a power of two, default 64).
// Dispatch: one workgroup per row, rows laid out as (x, y) with row = y · num_workgroups.x + x
// (so more than 65535 rows fit); surplus workgroups exit.

struct LayerNormParams {
    rows: u32,
    d: u32,
    eps: f32,
    _pad: u32,
}

override WG: u32 = 64u;

@group(0) @binding(0) var<uniform> p: LayerNormParams;
@group(0) @binding(1) var<storage, read_write> a: array<f32>;
@group(0) @binding(2) var<storage, read> r: array<f32>;
@group(0) @binding(3) var<storage, read> gamma: array<f32>;
@group(0) @binding(4) var<storage, read> beta: array<f32>;

var<workgroup> red: array<f32, WG>;

// Tree sum over the workgroup (WG must be a power of two); the result is uniform.
fn reduce_sum(t: u32, v: f32) -> f32 {
    red[t] = v;
    workgroupBarrier();
    for (var w = WG / 2u; w > 0u; w = w / 2u) {
        if (t < w) {
            red[t] = red[t] + red[t + w];
        }
        workgroupBarrier();
    }
    let total = red[0];
    workgroupBarrier();
    return total;
}

@compute @workgroup_size(WG, 1, 1)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let row = wid.y * nwg.x + wid.x;
    if (row >= p.rows) {
        return;
    }
    let t = lid.x;
    let base = row * p.d;
    let n = f32(p.d);

    var s = 0.0;
    for (var c = t; c < p.d; c += WG) {
        s += a[base + c] + r[base + c];
    }
    let mean = reduce_sum(t, s) / n;

    var q = 0.0;
    for (var c = t; c < p.d; c += WG) {
        let dv = (a[base + c] + r[base + c]) - mean;
        q += dv * dv;
    }
    let var_ = reduce_sum(t, q) / n;
    let inv = 1.0 / sqrt(var_ + p.eps);

    for (var c = t; c < p.d; c += WG) {
        let v = a[base + c] + r[base + c];
        a[base + c] = (v - mean) * inv * gamma[c] + beta[c];
    }
}
