// matmul.wgsl — y = act(x · w + b): nn.Linear on a batch of rows, with a fused epilogue.
// (math.wgsl is prepended by the registry.)
//
// Bindings (group 0):
//   0  uniform        p : MatmulParams { m, n, k, _pad }
//   1  storage, read  x : [m, k]  row-major activations, bound as vec4s (every storage buffer
//                                 is a whole number of vec4s: `GpuContext::storage_*`)
//   2  storage, read  w : [k, n4] the PyTorch weight [n, k] transposed and its rows padded with
//                                 zeros to n4 = ceil(n / 4)·4 ONCE at upload
//                                 (`s2m_gpu::weights::relayout_linear`), so a row of w is
//                                 contiguous along the output features and vec4-aligned
//   3  storage, read  b : [n]     bias
//   4  storage, rw    y : [m, n]
// Overrides: WG_X, WG_Y (threads, default 16 × 16); ACT (0 none, 1 exact-erf GELU, 2 SiLU);
// X4 (true: k % 4 == 0, x is staged with vec4 loads; false: scalar loads from the vec4 array,
// for any k — the host picks per launch).
// Geometry: each workgroup owns a BM × BN = (WG_Y·TM) × (WG_X·TN) tile of y; every thread
// accumulates a TM × TN (4 × 4) register block at rows ly + i·WG_Y, cols lx + j·WG_X, over
// BK = 16-wide slabs of x and w staged in workgroup memory with vec4 loads (w always, x when
// X4). Dispatch: (ceil(n / BN), ceil(m / BM), 1). Any m, n, k: out-of-range loads read 0 and
// out-of-range stores are skipped.

struct MatmulParams {
    m: u32,
    n: u32,
    k: u32,
    _pad: u32,
}

override WG_X: u32 = 16u;
override WG_Y: u32 = 16u;
override ACT: u32 = 0u;
override X4: bool = false;

const TM: u32 = 4u; // register block rows (hard-wired: acc0..acc3)
const TN: u32 = 4u; // register block columns (hard-wired: vec4)
const BK: u32 = 16u;

@group(0) @binding(0) var<uniform> p: MatmulParams;
@group(0) @binding(1) var<storage, read> x: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> w: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> b: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;

var<workgroup> xs: array<f32, WG_Y * TM * BK>;
var<workgroup> ws: array<f32, BK * WG_X * TN>;

// Write one register row: columns c, c + WG_X, c + 2·WG_X, c + 3·WG_X of output row r.
fn store_row(r: u32, c: u32, v: vec4<f32>) {
    if (r >= p.m) {
        return;
    }
    for (var j = 0u; j < TN; j++) {
        let cj = c + j * WG_X;
        if (cj < p.n) {
            y[r * p.n + cj] = activate(v[j] + b[cj], ACT);
        }
    }
}

@compute @workgroup_size(WG_X, WG_Y, 1)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let bm = WG_Y * TM;
    let bn = WG_X * TN;
    let threads = WG_X * WG_Y;
    let row0 = wid.y * bm;
    let col0 = wid.x * bn;

    // The 4 × 4 register block as four vec4 rows (explicit registers: dynamically indexed
    // private arrays end up in memory on some drivers).
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);

    for (var k0 = 0u; k0 < p.k; k0 += BK) {
        // Stage x[row0 .. row0+bm, k0 .. k0+BK] and w[k0 .. k0+BK, col0 .. col0+bn].
        if (X4) {
            // k % 4 == 0: a row's 4 consecutive values c .. c+3 are one aligned vec4, and
            // c < k implies c + 3 < k.
            for (var e = li; e < bm * BK / 4u; e += threads) {
                let r = row0 + e / (BK / 4u);
                let c = k0 + (e % (BK / 4u)) * 4u;
                var v = vec4<f32>(0.0);
                if (r < p.m && c < p.k) {
                    v = x[(r * p.k + c) / 4u];
                }
                let o = (e / (BK / 4u)) * BK + (e % (BK / 4u)) * 4u;
                xs[o] = v.x;
                xs[o + 1u] = v.y;
                xs[o + 2u] = v.z;
                xs[o + 3u] = v.w;
            }
        } else {
            for (var e = li; e < bm * BK; e += threads) {
                let r = row0 + e / BK;
                let c = k0 + e % BK;
                var v = 0.0;
                if (r < p.m && c < p.k) {
                    let i = r * p.k + c;
                    v = x[i / 4u][i % 4u];
                }
                xs[e] = v;
            }
        }
        // w rows are n4 long (zero-padded): col0 and every staged c are multiples of 4.
        let n4 = (p.n + 3u) / 4u * 4u;
        for (var e = li; e < BK * bn / 4u; e += threads) {
            let r = k0 + e / (bn / 4u);
            let c = col0 + (e % (bn / 4u)) * 4u;
            var v = vec4<f32>(0.0);
            if (r < p.k && c < n4) {
                v = w[(r * n4 + c) / 4u];
            }
            let o = (e / (bn / 4u)) * bn + (e % (bn / 4u)) * 4u;
            ws[o] = v.x;
            ws[o + 1u] = v.y;
            ws[o + 2u] = v.z;
            ws[o + 3u] = v.w;
        }
        workgroupBarrier();

        for (var kk = 0u; kk < BK; kk++) {
            let a = vec4<f32>(
                xs[lid.y * BK + kk],
                xs[(lid.y + WG_Y) * BK + kk],
                xs[(lid.y + 2u * WG_Y) * BK + kk],
                xs[(lid.y + 3u * WG_Y) * BK + kk],
            );
            let wrow = kk * bn + lid.x;
            let bv = vec4<f32>(ws[wrow], ws[wrow + WG_X], ws[wrow + 2u * WG_X], ws[wrow + 3u * WG_X]);
            acc0 += a.x * bv;
            acc1 += a.y * bv;
            acc2 += a.z * bv;
            acc3 += a.w * bv;
        }
        workgroupBarrier();
    }

    store_row(row0 + lid.y, col0 + lid.x, acc0);
    store_row(row0 + lid.y + WG_Y, col0 + lid.x, acc1);
    store_row(row0 + lid.y + 2u * WG_Y, col0 + lid.x, acc2);
    store_row(row0 + lid.y + 3u * WG_Y, col0 + lid.x, acc3);
}
