// peak.wgsl — FMA-throughput probe for the performance report (not used by inference).
// Every invocation runs 8 independent fma chains for `iters` iterations, then writes their
// sum so nothing is optimised away: 16 · iters FLOP per invocation.
//
// Bindings (group 0):
//   0  uniform        p   : PeakParams { iters, _pad ×3 }
//   1  storage, rw    out : [invocations]
// Overrides: WG (threads per workgroup, default 256).
// Dispatch: (groups, 1, 1); invocations = groups · WG.

struct PeakParams {
    iters: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

override WG: u32 = 256u;

@group(0) @binding(0) var<uniform> p: PeakParams;
@group(0) @binding(1) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(WG, 1, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let seed = f32(gid.x) * 1.0e-7;
    var a0 = seed;
    var a1 = seed + 0.1;
    var a2 = seed + 0.2;
    var a3 = seed + 0.3;
    var a4 = seed + 0.4;
    var a5 = seed + 0.5;
    var a6 = seed + 0.6;
    var a7 = seed + 0.7;
    let mul = 0.9999;
    let add = 1.0e-4;
    for (var i = 0u; i < p.iters; i++) {
        a0 = fma(a0, mul, add);
        a1 = fma(a1, mul, add);
        a2 = fma(a2, mul, add);
        a3 = fma(a3, mul, add);
        a4 = fma(a4, mul, add);
        a5 = fma(a5, mul, add);
        a6 = fma(a6, mul, add);
        a7 = fma(a7, mul, add);
    }
    out[gid.x] = a0 + a1 + a2 + a3 + a4 + a5 + a6 + a7;
}
