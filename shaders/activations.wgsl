// activations.wgsl — element-wise activations in place (math.wgsl is prepended by the registry).
// Used by the kernel parity tests (erf against libm) and available as stand-alone ops; the
// denoiser itself fuses GELU/SiLU into the matmul epilogue.
//
// Bindings (group 0):
//   0  uniform        p : ElementwiseParams { len, _pad ×3 }
//   1  storage, rw    v : [len]  overwritten with f(v)
// Entry points: `erf_map` (erf), `gelu_map` (exact GELU), `silu_map` (SiLU).
// Overrides: WG (threads per workgroup, default 256).
// Dispatch: flat, element = (y · num_workgroups.x + x) · WG + lid.

struct ElementwiseParams {
    len: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

override WG: u32 = 256u;

@group(0) @binding(0) var<uniform> p: ElementwiseParams;
@group(0) @binding(1) var<storage, read_write> v: array<f32>;

fn flat_index(wid: vec3<u32>, nwg: vec3<u32>, lid: vec3<u32>) -> u32 {
    return (wid.y * nwg.x + wid.x) * WG + lid.x;
}

@compute @workgroup_size(WG, 1, 1)
fn erf_map(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = flat_index(wid, nwg, lid);
    if (i < p.len) {
        v[i] = erf_f32(v[i]);
    }
}

@compute @workgroup_size(WG, 1, 1)
fn gelu_map(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = flat_index(wid, nwg, lid);
    if (i < p.len) {
        v[i] = gelu_f32(v[i]);
    }
}

@compute @workgroup_size(WG, 1, 1)
fn silu_map(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = flat_index(wid, nwg, lid);
    if (i < p.len) {
        v[i] = silu_f32(v[i]);
    }
}
