// embed.wgsl — assemble the transformer input sequence (MDM: cond token first, then frames,
// plus the sinusoidal positional encoding):
//   h[s, 0, c]   = (temb[c] + pemb[s, c]) + pe[0, c]               condition token
//   h[s, 1+n, c] = pose[(s mod batch)·frames + n, c] + pe[1+n, c]   frame n
// temb = embed_timestep(pe[t]) (shared by all sequences: one t per step), pemb = embed_prosody
// of each sequence's prosody vector (zeros for the unconditional half, giving exactly its bias),
// pose = poseEmbedding of the batch's x_t (the cond and uncond halves share x_t, so only
// `batch` rows are embedded and sequence s reads batch row s mod batch).
//
// Bindings (group 0):
//   0  uniform        p    : EmbedParams { seqs, batch, frames, d }
//   1  storage, read  pose : [batch·frames, d]
//   2  storage, read  temb : [d]
//   3  storage, read  pemb : [seqs, d]
//   4  storage, read  pe   : [max_len, d]  positional-encoding table (resident)
//   5  storage, rw    h    : [seqs, frames+1, d]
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

@compute @workgroup_size(WG, 1, 1)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let idx = (wid.y * nwg.x + wid.x) * WG + lid.x;
    let len = p.frames + 1u;
    if (idx >= p.seqs * len * p.d) {
        return;
    }
    let c = idx % p.d;
    let row = idx / p.d;
    let pos = row % len;
    let s = row / len;
    if (pos == 0u) {
        h[idx] = (temb[c] + pemb[s * p.d + c]) + pe[c];
    } else {
        let src = ((s % p.batch) * p.frames + (pos - 1u)) * p.d + c;
        h[idx] = pose[src] + pe[pos * p.d + c];
    }
}
