// step.wgsl — classifier-free guidance + one reverse-diffusion step, in place on x.
// Mirrors `s2m_core::diffusion::step::{cfg, apply}` with the SAME f32 scalars
// (`s2m_core::diffusion::step::coefs`, written into the uniform by the host) and the same
// operation order:
//   x0 = guided ? u + s·(c - u) : c            (c, u: cond / uncond x0 predictions)
//   DDPM: x' = (coef1·x0 + coef2·x) + noise_scale·z
//   DDIM: eps = (sqrt_recip_ab·x - x0) / sqrt_recipm1_ab;  x' = (x0·sqrt_ab_prev + dir_coef·eps) + sigma·z
// (The CPU path rounds after every operation; a GPU compiler may contract a·b + c into an fma,
// which moves a result by at most ~1 ulp per step.)
//
// Bindings (group 0):
//   0  uniform        p  : StepParams { kind, guided, batch, frames, dim, guidance, c0..c4, step }
//                          kind 0 = DDPM (c0 coef1, c1 coef2, c2 noise_scale),
//                          kind 1 = DDIM (c0 sqrt_recip_ab, c1 sqrt_recipm1_ab, c2 sqrt_ab_prev,
//                                         c3 dir_coef, c4 sigma)
//   1  storage, read  x0 : [seqs, frames+1, dim]  poseFinal output for every sequence position;
//                          position 0 (the condition token) is skipped; sequences 0..batch are
//                          conditional, batch..2·batch unconditional (when guided)
//   2  storage, read  z  : [batch, frames, dim]   this step's standard-normal draw (host-generated)
//   3  storage, rw    x  : [batch, frames, dim] + 1  the current sample, updated in place, then
//                          ONE overflow slot at index batch·frames·dim: 0 until an update is
//                          not finite, then the step (j + 1) where that first happened (every
//                          writer of one dispatch writes the same value; later steps keep it).
//                          The host zeroes it per call and reads it with the final readback.
// Overrides: WG (threads per workgroup, default 256).
// Dispatch: flat over batch·frames·dim elements, element = (y · num_workgroups.x + x) · WG + lid.

struct StepParams {
    kind: u32,
    guided: u32,
    batch: u32,
    frames: u32,
    dim: u32,
    guidance: f32,
    c0: f32,
    c1: f32,
    c2: f32,
    c3: f32,
    c4: f32,
    step: u32,
}

override WG: u32 = 256u;

@group(0) @binding(0) var<uniform> p: StepParams;
@group(0) @binding(1) var<storage, read> x0: array<f32>;
@group(0) @binding(2) var<storage, read> z: array<f32>;
@group(0) @binding(3) var<storage, read_write> x: array<f32>;

@compute @workgroup_size(WG, 1, 1)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let idx = (wid.y * nwg.x + wid.x) * WG + lid.x;
    let per = p.frames * p.dim;
    if (idx >= p.batch * per) {
        return;
    }
    let b = idx / per;
    let rem = idx % per;
    let len = p.frames + 1u;
    let c = x0[(b * len + 1u) * p.dim + rem];
    var pred = c;
    if (p.guided != 0u) {
        let u = x0[((p.batch + b) * len + 1u) * p.dim + rem];
        pred = u + p.guidance * (c - u);
    }
    let xt = x[idx];
    let zi = z[idx];
    var next: f32;
    if (p.kind == 0u) {
        let mean = p.c0 * pred + p.c1 * xt;
        next = mean + p.c2 * zi;
    } else {
        let eps = (p.c0 * xt - pred) / p.c1;
        let mean = pred * p.c2 + p.c3 * eps;
        next = mean + p.c4 * zi;
    }
    x[idx] = next;
    // Exponent all ones: inf or NaN (bit test; fast-math cannot fold it away).
    if ((bitcast<u32>(next) & 0x7f800000u) == 0x7f800000u) {
        let slot = p.batch * per;
        if (x[slot] == 0.0) {
            x[slot] = f32(p.step);
        }
    }
}
