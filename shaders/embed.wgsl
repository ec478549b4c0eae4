// embed.wgsl — assemble the transformer input sequence (MDM: cond token first, then frames,
// plus the sinusoidal positional encoding):
//   h[s, 0, c]   = (temb[c] + pemb[s, c]) + pe[0, c]               condition token
//   h[s, 1+n, c] = pose[(s mod batch)·frames + n, c] + pe[1+n, c]   frame n            (main)
//   h[s, 1+n, c] = (pose[(s mod batch)·frames + n, c] + fe) + pe[1+n, c]        (main_frames)
// temb = embed_timestep(pe[t]) (shared by all sequences: one t per step), pemb = embed_prosody
// of each sequence's prosody vector (zeros for the unconditional half, giving exactly its bias),
// pose = poseEmbedding of the batch's x_t (the cond and uncond halves share x_t, so only
// `batch` rows are embedded and sequence s reads batch row s mod batch).
// `main_frames` is for models with frame features (ours, not MDM's): fe = femb[s·frames + n, c],
// embed_frames of sequence s's frame features, for the conditional sequences s < batch, and
// fe = fbias[c] (embed_frames.bias: what zero features give) for the unconditional half. The
// association order is the CPU path's: (pose + frame embedding) + pe. `main` does not read
// bindings 6 and 7 (its bind-group layout has none).
//
// Bindings (group 0):
//   0  uniform        p     : EmbedParams { seqs, batch, frames, d }
//   1  storage, read  pose  : [batch·frames, d]
//   2  storage, read  temb  : [d]
//   3  storage, read  pemb  : [seqs, d]
//   4  storage, read  pe    : [max_len, d]  positional-encoding table (resident)
//   5  storage, rw    h     : [seqs, frames+1, d]
//   6  storage, read  femb  : [batch·frames, d]  (main_frames)
//   7  storage, read  fbias : [d]                (main_frames)
// Overrides: WG (threads per workgroup, default 256).
// Dispatch: flat over seqs·(frames+1)·d elements, element = (y · num_workgroups.x + x) · WG + lid.

struct EmbedParams {
    seqs: u32,
    batch: u32,
    frames: u32,
    d: u32,
}

override WG: u32 = 256u;

@group(0) @binding(0) var<uniform> p: EmbedParams;
@group(0) @binding(1) var<storage, read> pose: array<f32>;
@group(0) @binding(2) var<storage, read> temb: array<f32>;
@group(0) @binding(3) var<storage, read> pemb: array<f32>;
@group(0) @binding(4) var<storage, read> pe: array<f32>;
@group(0) @binding(5) var<storage, read_write> h: array<f32>;
@group(0) @binding(6) var<storage, read> femb: array<f32>;
@group(0) @binding(7) var<storage, read> fbias: array<f32>;

// Element `idx` of h as (sequence s, position pos, feature c); pos 0 is the condition token.
struct Element {
    s: u32,
    pos: u32,
    c: u32,
}

fn element(idx: u32) -> Element {
    let len = p.frames + 1u;
    let row = idx / p.d;
    return Element(row / len, row % len, idx % p.d);
}

fn token(e: Element) -> f32 {
    return (temb[e.c] + pemb[e.s * p.d + e.c]) + pe[e.c];
}

// Index into pose (and femb) of frame pos - 1 of sequence s's sample.
fn frame_src(e: Element) -> u32 {
    return ((e.s % p.batch) * p.frames + (e.pos - 1u)) * p.d + e.c;
}

@compute @workgroup_size(WG, 1, 1)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let idx = (wid.y * nwg.x + wid.x) * WG + lid.x;
    if (idx >= p.seqs * (p.frames + 1u) * p.d) {
        return;
    }
    let e = element(idx);
    if (e.pos == 0u) {
        h[idx] = token(e);
    } else {
        h[idx] = pose[frame_src(e)] + pe[e.pos * p.d + e.c];
    }
}

@compute @workgroup_size(WG, 1, 1)
fn main_frames(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let idx = (wid.y * nwg.x + wid.x) * WG + lid.x;
    if (idx >= p.seqs * (p.frames + 1u) * p.d) {
        return;
    }
    let e = element(idx);
    if (e.pos == 0u) {
        h[idx] = token(e);
    } else {
        let src = frame_src(e);
        var fe = fbias[e.c];
        if (e.s < p.batch) {
            fe = femb[src];
        }
        h[idx] = (pose[src] + fe) + pe[e.pos * p.d + e.c];
    }
}
