//! The denoiser forward on the device: preallocated activations and the recorded list of
//! kernel launches ([`Plan`]) replayed for every call.
//!
//! Buffer layout (all f32, row-major; `seqs` sequences of `len = frames + 1` rows, rows =
//! seqs·len; the first `batch` sequences are conditional, the rest — when guided — the
//! unconditional copies, which share x_t):
//!
//! | buffer | shape | written by |
//! |---|---|---|
//! | `x` | `[batch, frames, 129]` | host (x_T / forward input), then the step kernel in place |
//! | `prosody` | `[seqs, E]` | host, once per call (zero rows = null condition) |
//! | `feats` | `[batch·frames, frame_dim]` | host, once per call (frame features; models with `embed_frames` only) |
//! | `femb` | `[batch·frames, d]` | embed_frames(feats), once per call (the plan's `per_call` launch) |
//! | `z` | `[batch, frames, 129]` | host, once per step (portable noise) |
//! | `step_params` | uniform `StepParams` | host, once per step |
//! | `pe_t` | `[d]` | GPU copy of `pe[t]` at the start of each forward |
//! | `pose` | `[batch·frames, d]` | poseEmbedding(x) |
//! | `t_hidden`, `temb` | `[d]` | time_embed.0 + SiLU, time_embed.2 |
//! | `pemb` | `[seqs, d]` | embed_prosody(prosody) |
//! | `h` | `[rows, d]` | embed kernel, then the residual stream (LayerNorm in place) |
//! | `qkv` | `[rows, 3d]` | in_proj |
//! | `attn` | `[rows, d]` | attention |
//! | `tmp` | `[rows, d]` | out_proj / linear2 (the sub-layer output added by LayerNorm) |
//! | `ff` | `[rows, ff]` | linear1 + GELU |
//! | `x0` | `[rows, 129]` | poseFinal on every row (the condition-token rows are ignored) |
//!
//! Frame features (models with `embed_frames`): `femb` is computed once per call, not per step
//! — the features do not change between steps — by [`Plan::per_call`], which the caller records
//! ahead of the first forward (the sampler: at the head of the first step's submit). The embed
//! kernel adds `femb` row `s·frames + n` to frame n of the conditional sequences s < batch and
//! `embed_frames.bias` (what zero features give) to those of the unconditional half.

use std::sync::Arc;

use ndarray::{Array3, ArrayView2, ArrayView3};
use s2m_core::config::DenoiserConfig;
use s2m_core::mdm::Mdm;

use crate::kernels::{
    Act, AttentionParams, Dispatch, EmbedParams, FLAT_WG, Kernel, LayerNormParams, MatmulParams, MatmulTile,
    StepParams, flat_groups,
};
use crate::weights::{GpuLayerNorm, GpuLinear, GpuMdm};
use crate::{Error, GpuContext, Result};

/// The shape a workspace is planned for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shape {
    /// B, samples (distinct x_t).
    pub batch: usize,
    /// Sequences through the transformer: B, or 2B with the unconditional copies.
    pub seqs: usize,
    /// N, motion frames per sample.
    pub frames: usize,
}

impl Shape {
    /// Rows through the transformer, seqs·(N+1).
    pub fn rows(&self) -> usize {
        self.seqs * (self.frames + 1)
    }
}

/// Element counts of every activation buffer for a shape.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Sizes {
    x: usize,
    prosody: usize,
    /// 0 for models without frame features (and `femb` too).
    feats: usize,
    femb: usize,
    pose: usize,
    pemb: usize,
    h: usize,
    qkv: usize,
    ff: usize,
    x0: usize,
}

impl Sizes {
    fn of(cfg: &DenoiserConfig, s: Shape) -> Self {
        let (d, dim, rows) = (cfg.latent_dim, cfg.motion_dim, s.rows());
        Self {
            // + the step kernel's overflow slot (step.wgsl).
            x: s.batch * s.frames * dim + 1,
            prosody: s.seqs * cfg.prosody_dim,
            feats: s.batch * s.frames * cfg.frame_dim,
            femb: if cfg.frame_dim > 0 { s.batch * s.frames * d } else { 0 },
            pose: s.batch * s.frames * d,
            pemb: s.seqs * d,
            h: rows * d,
            qkv: rows * 3 * d,
            ff: rows * cfg.ff_size,
            x0: rows * dim,
        }
    }

    /// Every activation buffer [`Buffers::new`] allocates from these sizes, with its name and
    /// element count (`z` has `x`'s size; `attn` and `tmp` have `h`'s; `feats` and `femb` are
    /// allocated only when non-empty).
    fn buffers(&self) -> [(&'static str, usize); 13] {
        [
            ("x", self.x),
            ("prosody", self.prosody),
            ("feats", self.feats),
            ("femb", self.femb),
            ("z", self.x),
            ("pose", self.pose),
            ("pemb", self.pemb),
            ("h", self.h),
            ("qkv", self.qkv),
            ("attn", self.h),
            ("tmp", self.h),
            ("ff", self.ff),
            ("x0", self.x0),
        ]
    }

    /// Refuse sizes any of whose buffers exceeds `max_storage_buffer_binding_size` or
    /// `max_buffer_size` (or would need element indices beyond u32, the kernels' index type).
    fn check(&self, limits: &wgpu::Limits, shape: Shape) -> Result<()> {
        let cap = limits.max_storage_buffer_binding_size.min(limits.max_buffer_size);
        let worst = self.buffers().into_iter().max_by_key(|b| b.1).unwrap_or(("x", self.x));
        let (name, elems) = worst;
        let bytes = crate::context::storage_len(elems) as u64 * 4;
        if bytes > cap || elems as u64 > u64::from(u32::MAX) {
            return Err(Error::Unsupported(format!(
                "activation buffer {name} of {bytes} bytes exceeds the device's largest storage buffer \
                 ({cap} bytes: max_storage_buffer_binding_size {}, max_buffer_size {}) \
                 for batch {} × {} frames, {} sequences",
                limits.max_storage_buffer_binding_size, limits.max_buffer_size, shape.batch, shape.frames, shape.seqs
            )));
        }
        Ok(())
    }

    fn fits(&self, cap: &Sizes) -> bool {
        self.x <= cap.x
            && self.prosody <= cap.prosody
            && self.feats <= cap.feats
            && self.femb <= cap.femb
            && self.pose <= cap.pose
            && self.pemb <= cap.pemb
            && self.h <= cap.h
            && self.qkv <= cap.qkv
            && self.ff <= cap.ff
            && self.x0 <= cap.x0
    }

    fn max(&self, o: &Sizes) -> Sizes {
        Sizes {
            x: self.x.max(o.x),
            prosody: self.prosody.max(o.prosody),
            feats: self.feats.max(o.feats),
            femb: self.femb.max(o.femb),
            pose: self.pose.max(o.pose),
            pemb: self.pemb.max(o.pemb),
            h: self.h.max(o.h),
            qkv: self.qkv.max(o.qkv),
            ff: self.ff.max(o.ff),
            x0: self.x0.max(o.x0),
        }
    }
}

/// The frame-feature buffers of a model with `embed_frames` (see the module table).
#[derive(Debug)]
pub struct FrameBuffers {
    pub feats: wgpu::Buffer,
    pub femb: wgpu::Buffer,
}

/// Preallocated activation buffers (see the module table).
#[derive(Debug)]
pub struct Buffers {
    cap: Sizes,
    pub x: wgpu::Buffer,
    pub prosody: wgpu::Buffer,
    /// `None` for models without frame features.
    pub frame_features: Option<FrameBuffers>,
    pub z: wgpu::Buffer,
    pub step_params: wgpu::Buffer,
    pub pe_t: wgpu::Buffer,
    pub pose: wgpu::Buffer,
    pub t_hidden: wgpu::Buffer,
    pub temb: wgpu::Buffer,
    pub pemb: wgpu::Buffer,
    pub h: wgpu::Buffer,
    pub qkv: wgpu::Buffer,
    pub attn: wgpu::Buffer,
    pub tmp: wgpu::Buffer,
    pub ff: wgpu::Buffer,
    pub x0: wgpu::Buffer,
}

impl Buffers {
    fn new(ctx: &GpuContext, m: &GpuMdm, cap: Sizes) -> Self {
        let d = m.cfg.latent_dim;
        let z = |label: &str, n: usize| ctx.storage_zeroed(label, n);
        Self {
            x: z("x", cap.x),
            prosody: z("prosody", cap.prosody),
            frame_features: (cap.femb > 0).then(|| FrameBuffers {
                feats: z("frame features", cap.feats),
                femb: z("frame emb", cap.femb),
            }),
            z: z("z", cap.x),
            step_params: ctx.uniform("step params", &StepParams::default()),
            pe_t: z("pe[t]", d),
            pose: z("pose", cap.pose),
            t_hidden: z("time hidden", d),
            temb: z("time emb", d),
            pemb: z("prosody emb", cap.pemb),
            h: z("h", cap.h),
            qkv: z("qkv", cap.qkv),
            attn: z("attn", cap.h),
            tmp: z("tmp", cap.h),
            ff: z("ff", cap.ff),
            x0: z("x0", cap.x0),
            cap,
        }
    }
}

/// The recorded launches for one shape: the forward, then (last) the CFG + step update; and
/// the launches run once per call, before the first forward.
#[derive(Debug)]
pub struct Plan {
    pub shape: Shape,
    /// Once per call (empty for models without frame features): `embed_frames` of the
    /// conditional sequences' frame features into `femb`. Recorded ahead of the first forward
    /// ([`GpuDenoiser::encode_per_call`]), not replayed per step.
    pub per_call: Vec<Dispatch>,
    /// FLOPs of `per_call`.
    pub per_call_flops: f64,
    pub dispatches: Vec<Dispatch>,
    /// Number of leading dispatches that make up the denoiser forward.
    pub forward_len: usize,
    /// FLOPs of one forward (2 per multiply-add, matmuls and attention).
    pub forward_flops: f64,
    /// Per-launch labels and FLOPs, parallel to `dispatches` (for the report).
    pub costs: Vec<(&'static str, f64)>,
    _uniforms: Vec<wgpu::Buffer>,
}

struct Builder<'a> {
    ctx: &'a GpuContext,
    dispatches: Vec<Dispatch>,
    costs: Vec<(&'static str, f64)>,
    uniforms: Vec<wgpu::Buffer>,
}

impl Builder<'_> {
    fn push<T: bytemuck::Pod>(
        &mut self,
        label: &'static str,
        flops: f64,
        kernel: Kernel,
        params: &T,
        storages: &[&wgpu::Buffer],
        groups: [u32; 3],
    ) {
        let u = self.ctx.uniform(label, params);
        let bind_group = self.ctx.kernels().bind(self.ctx.device(), kernel, &u, storages);
        self.uniforms.push(u);
        self.dispatches.push(Dispatch {
            kernel,
            bind_group,
            groups,
        });
        self.costs.push((label, flops));
    }

    fn linear(&mut self, label: &'static str, x: &wgpu::Buffer, l: &GpuLinear, y: &wgpu::Buffer, m: usize, act: Act) {
        let p = MatmulParams {
            m: m as u32,
            n: l.out_dim as u32,
            k: l.in_dim as u32,
            _pad: 0,
        };
        let flops = 2.0 * (m * l.in_dim * l.out_dim) as f64;
        self.push(
            label,
            flops,
            Kernel::matmul(act, l.in_dim),
            &p,
            &[x, &l.w, &l.b, y],
            self.ctx.kernels().matmul_groups(m, l.out_dim),
        );
    }

    fn layer_norm(
        &mut self,
        label: &'static str,
        a: &wgpu::Buffer,
        r: &wgpu::Buffer,
        n: &GpuLayerNorm,
        rows: usize,
        d: usize,
    ) {
        let p = LayerNormParams {
            rows: rows as u32,
            d: d as u32,
            eps: n.eps,
            _pad: 0,
        };
        let groups = flat_groups(rows, 1);
        self.push(label, 0.0, Kernel::LayerNorm, &p, &[a, r, &n.gamma, &n.beta], groups);
    }
}

/// Check `shape` against the device `limits` BEFORE anything is allocated or recorded: every
/// activation buffer against `max_storage_buffer_binding_size` and `max_buffer_size`, every
/// launch grid of the plan against `max_compute_workgroups_per_dimension`. Returns the
/// activation sizes. (The pe-table bound on frames is the caller's: it needs the model.)
fn check_limits(cfg: &DenoiserConfig, shape: Shape, limits: &wgpu::Limits, tile: MatmulTile) -> Result<Sizes> {
    let need = Sizes::of(cfg, shape);
    need.check(limits, shape)?;
    let limit = u64::from(limits.max_compute_workgroups_per_dimension);
    let (d, dim, rows, len) = (cfg.latent_dim, cfg.motion_dim, shape.rows(), shape.frames + 1);
    let grid_err = |what: &str, g: [u64; 3]| {
        Error::Unsupported(format!(
            "{what} grid {g:?} exceeds max_compute_workgroups_per_dimension {limit} \
             (batch {} × {} frames, {} sequences)",
            shape.batch, shape.frames, shape.seqs
        ))
    };
    // attention: one workgroup per (query row, head, sequence)
    let g = [len as u64, cfg.num_heads as u64, shape.seqs as u64];
    if g.iter().any(|&v| v > limit) {
        return Err(grid_err("attention", g));
    }
    // matmuls: (ceil(n / BN), ceil(m / BM), 1) for every Linear of the plan
    let matmuls = [
        (shape.batch * shape.frames, d), // poseEmbedding, embed_frames
        (1, d),                          // time_embed.0 / .2
        (shape.seqs, d),                 // embed_prosody
        (rows, 3 * d),                   // in_proj
        (rows, d),                       // out_proj, linear2
        (rows, cfg.ff_size),             // linear1
        (rows, dim),                     // poseFinal
    ];
    for (m, n) in matmuls {
        let g = [
            (n as u64).div_ceil(u64::from(tile.bn())),
            (m as u64).div_ceil(u64::from(tile.bm())),
            1,
        ];
        if g.iter().any(|&v| v > limit) {
            return Err(grid_err(&format!("matmul [{m} × {n}]"), g));
        }
    }
    // flat kernels fold into (65535, y): embed, layernorm (one workgroup per row), step
    for (what, items, per) in [
        ("embed", rows * d, FLAT_WG),
        ("layernorm", rows, 1),
        ("step", shape.batch * shape.frames * dim, FLAT_WG),
    ] {
        let g = flat_groups(items, per).map(u64::from);
        if g.iter().any(|&v| v > limit) {
            return Err(grid_err(what, g));
        }
    }
    Ok(need)
}

/// Record the forward (and step) launches of `m` for `shape` over `b` (after [`check_limits`]).
fn build_plan(ctx: &GpuContext, m: &GpuMdm, b: &Buffers, shape: Shape) -> Result<Plan> {
    let cfg = &m.cfg;
    let (d, heads, hd) = (cfg.latent_dim, cfg.num_heads, m.head_dim());
    let len = shape.frames + 1;
    let rows = shape.rows();
    let mut bl = Builder {
        ctx,
        dispatches: Vec::new(),
        costs: Vec::new(),
        uniforms: Vec::new(),
    };
    // Once per call: the frame embedding of the B conditional sequences (the unconditional
    // half reads embed_frames.bias in the embed kernel). Moved out of the per-step list below.
    let frames = match (&m.embed_frames, &b.frame_features) {
        (Some(ef), Some(fb)) => Some((ef, fb)),
        (None, None) => None,
        _ => {
            return Err(Error::InvalidArgument(
                "frame-feature buffers do not match the model".into(),
            ));
        }
    };
    if let Some((ef, fb)) = frames {
        bl.linear(
            "embed_frames",
            &fb.feats,
            ef,
            &fb.femb,
            shape.batch * shape.frames,
            Act::None,
        );
    }
    let per_call = std::mem::take(&mut bl.dispatches);
    let per_call_flops = std::mem::take(&mut bl.costs).iter().map(|c| c.1).sum();
    bl.linear(
        "poseEmbedding",
        &b.x,
        &m.pose_embedding,
        &b.pose,
        shape.batch * shape.frames,
        Act::None,
    );
    bl.linear("time_embed.0+silu", &b.pe_t, &m.time_embed_0, &b.t_hidden, 1, Act::Silu);
    bl.linear("time_embed.2", &b.t_hidden, &m.time_embed_2, &b.temb, 1, Act::None);
    bl.linear(
        "embed_prosody",
        &b.prosody,
        &m.embed_prosody,
        &b.pemb,
        shape.seqs,
        Act::None,
    );
    let ep = EmbedParams {
        seqs: shape.seqs as u32,
        batch: shape.batch as u32,
        frames: shape.frames as u32,
        d: d as u32,
    };
    let groups = flat_groups(rows * d, FLAT_WG);
    match frames {
        None => bl.push(
            "embed+pe",
            0.0,
            Kernel::Embed { frames: false },
            &ep,
            &[&b.pose, &b.temb, &b.pemb, &m.pe, &b.h],
            groups,
        ),
        Some((ef, fb)) => bl.push(
            "embed+frames+pe",
            0.0,
            Kernel::Embed { frames: true },
            &ep,
            &[&b.pose, &b.temb, &b.pemb, &m.pe, &b.h, &fb.femb, &ef.b],
            groups,
        ),
    }
    for l in &m.layers {
        bl.linear("in_proj", &b.h, &l.in_proj, &b.qkv, rows, Act::None);
        let ap = AttentionParams {
            seqs: shape.seqs as u32,
            len: len as u32,
            heads: heads as u32,
            head_dim: hd as u32,
            scale: 1.0 / (hd as f32).sqrt(), // exactly ops::attention's f32 scale
            window: cfg.attn_window as u32,
            ..Default::default()
        };
        let aflops = 4.0 * (shape.seqs * heads * len * len * hd) as f64;
        bl.push(
            "attention",
            aflops,
            Kernel::attention(len),
            &ap,
            &[&b.qkv, &b.attn],
            [len as u32, heads as u32, shape.seqs as u32],
        );
        bl.linear("out_proj", &b.attn, &l.out_proj, &b.tmp, rows, Act::None);
        bl.layer_norm("norm1(+res)", &b.h, &b.tmp, &l.norm1, rows, d);
        bl.linear("linear1+gelu", &b.h, &l.linear1, &b.ff, rows, Act::Gelu);
        bl.linear("linear2", &b.ff, &l.linear2, &b.tmp, rows, Act::None);
        bl.layer_norm("norm2(+res)", &b.h, &b.tmp, &l.norm2, rows, d);
    }
    bl.linear("poseFinal", &b.h, &m.pose_final, &b.x0, rows, Act::None);
    let forward_len = bl.dispatches.len();
    let forward_flops = bl.costs.iter().map(|c| c.1).sum();
    // The step launch reads the (host-written) step uniform directly.
    let elems = shape.batch * shape.frames * cfg.motion_dim;
    let bind_group = ctx
        .kernels()
        .bind(ctx.device(), Kernel::Step, &b.step_params, &[&b.x0, &b.z, &b.x]);
    bl.dispatches.push(Dispatch {
        kernel: Kernel::Step,
        bind_group,
        groups: flat_groups(elems, FLAT_WG),
    });
    bl.costs.push(("cfg+step", 0.0));
    Ok(Plan {
        shape,
        per_call,
        per_call_flops,
        dispatches: bl.dispatches,
        forward_len,
        forward_flops,
        costs: bl.costs,
        _uniforms: bl.uniforms,
    })
}

/// The error for frame features of the wrong shape, or given to / missing for the wrong model.
fn frame_shape_error(got: Option<Vec<usize>>, batch: usize, frames: usize, frame_dim: usize) -> Error {
    Error::InvalidArgument(match (got, frame_dim) {
        (Some(s), 0) => format!("frame features {s:?} given, but the model takes none (frame_dim 0)"),
        (None, fd) => format!("the model takes frame features [{batch}, {frames}, {fd}]; none given"),
        (Some(s), fd) => format!("frame features have shape {s:?}, expected [{batch}, {frames}, {fd}]"),
    })
}

/// Activations + plan for one shape (buffers reused while later shapes fit).
#[derive(Debug)]
pub struct Workspace {
    pub buffers: Buffers,
    pub plan: Plan,
}

/// The denoiser on the device: resident weights, a reusable workspace.
#[derive(Debug)]
pub struct GpuDenoiser {
    ctx: Arc<GpuContext>,
    model: GpuMdm,
    ws: Option<Workspace>,
}

impl GpuDenoiser {
    /// Upload `mdm`'s weights once.
    pub fn new(ctx: Arc<GpuContext>, mdm: &Mdm) -> Result<Self> {
        let model = GpuMdm::upload(&ctx, mdm)?;
        log::info!(
            "s2m-gpu: denoiser uploaded ({:.1} MB: d {}, {} layers, {} heads)",
            model.bytes as f64 / 1e6,
            model.cfg.latent_dim,
            model.cfg.num_layers,
            model.cfg.num_heads
        );
        Ok(Self { ctx, model, ws: None })
    }

    /// The context.
    pub fn context(&self) -> &Arc<GpuContext> {
        &self.ctx
    }

    /// The resident model.
    pub fn model(&self) -> &GpuMdm {
        &self.model
    }

    /// The current workspace (after a call).
    pub fn workspace(&self) -> Option<&Workspace> {
        self.ws.as_ref()
    }

    /// Make the workspace fit `shape`: nothing if it is already planned for it, a new plan over
    /// the same buffers if they are large enough, new buffers only when the shape grows.
    /// Returns whether buffers were (re)allocated.
    ///
    /// The shape is checked against the device limits (every buffer size, every launch grid)
    /// before anything is touched, so an unsupported shape leaves the current workspace as it
    /// was; so does a failed re-plan. A failed allocation (out of memory) leaves none: the old
    /// buffers are released before the larger ones are requested, so the peak is one workspace.
    pub fn ensure(&mut self, shape: Shape) -> Result<bool> {
        if shape.batch == 0 || shape.frames == 0 || shape.seqs < shape.batch {
            return Err(Error::InvalidArgument(format!("workspace shape {shape:?}")));
        }
        if shape.frames + 1 > self.model.pe_rows {
            return Err(Error::InvalidArgument(format!(
                "{} frames: the pe table has {} rows (max_len), so at most {} frames",
                shape.frames,
                self.model.pe_rows,
                self.model.pe_rows - 1
            )));
        }
        let limits = self.ctx.device().limits();
        let need = check_limits(&self.model.cfg, shape, &limits, self.ctx.kernels().matmul_tile())?;
        let ctx = Arc::clone(&self.ctx);
        let model = &self.model;
        match &mut self.ws {
            Some(ws) if ws.plan.shape == shape => Ok(false),
            Some(ws) if need.fits(&ws.buffers.cap) => {
                let plan = ctx.scoped("planning the forward", || build_plan(&ctx, model, &ws.buffers, shape))??;
                ws.plan = plan;
                Ok(false)
            }
            slot => {
                // Each field is the max of two sizes already checked against these limits.
                let cap = slot.as_ref().map_or(need, |w| need.max(&w.buffers.cap));
                log::debug!("s2m-gpu: allocating activations for {shape:?}");
                *slot = None;
                let ws = ctx.scoped("allocating activations", || -> Result<Workspace> {
                    let buffers = Buffers::new(&ctx, model, cap);
                    let plan = build_plan(&ctx, model, &buffers, shape)?;
                    Ok(Workspace { buffers, plan })
                })??;
                *slot = Some(ws);
                Ok(true)
            }
        }
    }

    /// Record the plan's once-per-call launches ([`Plan::per_call`]: the frame embedding of a
    /// model with frame features; nothing otherwise) into `encoder`, ahead of the first
    /// [`Self::encode`] after the frame features were written.
    pub fn encode_per_call(&self, encoder: &mut wgpu::CommandEncoder) -> Result<()> {
        let ws = self
            .ws
            .as_ref()
            .ok_or_else(|| Error::InvalidArgument("encode before ensure".into()))?;
        if !ws.plan.per_call.is_empty() {
            self.ctx.kernels().encode(encoder, &ws.plan.per_call);
        }
        Ok(())
    }

    /// Record one forward at original timestep `t` (copy `pe[t]`, then the forward launches,
    /// plus the step launch when `with_step`) into `encoder`.
    pub fn encode(&self, encoder: &mut wgpu::CommandEncoder, t: usize, with_step: bool) -> Result<()> {
        let ws = self
            .ws
            .as_ref()
            .ok_or_else(|| Error::InvalidArgument("encode before ensure".into()))?;
        if t >= self.model.pe_rows {
            return Err(Error::InvalidArgument(format!(
                "timestep {t} outside the pe table ({} rows)",
                self.model.pe_rows
            )));
        }
        let d = self.model.cfg.latent_dim as u64;
        encoder.copy_buffer_to_buffer(&self.model.pe, t as u64 * d * 4, &ws.buffers.pe_t, 0, d * 4);
        let n = if with_step {
            ws.plan.dispatches.len()
        } else {
            ws.plan.forward_len
        };
        self.ctx.kernels().encode(encoder, &ws.plan.dispatches[..n]);
        Ok(())
    }

    /// Write the forward inputs: `x [batch, N, 129]`, the sequences' prosody rows and, for a
    /// model with frame features, the raw features `[batch, N, frame_dim]` of the batch (the
    /// conditional sequences'; required exactly then).
    pub fn write_inputs(&self, x: &[f32], prosody: &[f32], feats: Option<&[f32]>) -> Result<()> {
        let ws = self
            .ws
            .as_ref()
            .ok_or_else(|| Error::InvalidArgument("write before ensure".into()))?;
        let shape = ws.plan.shape;
        let frame_dim = self.model.cfg.frame_dim;
        let fb = match (&ws.buffers.frame_features, feats) {
            (Some(fb), Some(f)) if f.len() == shape.batch * shape.frames * frame_dim => Some((fb, f)),
            (None, None) => None,
            (_, f) => {
                return Err(Error::InvalidArgument(format!(
                    "frame features: {} values given, expected {} ([{}, {}, {frame_dim}])",
                    f.map_or(0, <[f32]>::len),
                    shape.batch * shape.frames * frame_dim,
                    shape.batch,
                    shape.frames
                )));
            }
        };
        let q = self.ctx.queue();
        q.write_buffer(&ws.buffers.x, 0, bytemuck::cast_slice(x));
        // Zero the step kernel's overflow slot right after x (step.wgsl).
        q.write_buffer(&ws.buffers.x, (x.len() * 4) as u64, bytemuck::bytes_of(&0f32));
        q.write_buffer(&ws.buffers.prosody, 0, bytemuck::cast_slice(prosody));
        if let Some((fb, f)) = fb {
            q.write_buffer(&fb.feats, 0, bytemuck::cast_slice(f));
        }
        Ok(())
    }

    /// Overwrite part of the sample buffer x `[batch, N, 129]`, starting at value `offset`
    /// (inpainted frames; ordered after the previous submit and before the next, like every
    /// queue write).
    pub fn write_x_at(&self, offset: usize, values: &[f32]) -> Result<()> {
        let ws = self
            .ws
            .as_ref()
            .ok_or_else(|| Error::InvalidArgument("write before ensure".into()))?;
        let end = offset.checked_add(values.len());
        let cap = (ws.buffers.x.size() / 4) as usize;
        if end.is_none_or(|e| e > cap) {
            return Err(Error::InvalidArgument(format!(
                "write of {} values at {offset} past the sample buffer ({cap} values)",
                values.len()
            )));
        }
        self.ctx
            .queue()
            .write_buffer(&ws.buffers.x, (offset * 4) as u64, bytemuck::cast_slice(values));
        Ok(())
    }

    /// x0̂ = denoiser(x_t, t, prosody) for `x_t [B, N, 129]`, `prosody [B, E]` (B sequences,
    /// no CFG duplication) of a model without frame features: the same contract as
    /// [`Mdm::forward`].
    pub fn forward(&mut self, x_t: ArrayView3<'_, f32>, t: usize, prosody: ArrayView2<'_, f32>) -> Result<Array3<f32>> {
        self.forward_with_frame_features(x_t, t, prosody, None)
    }

    /// [`Self::forward`] for a model with frame features: `frames [B, N, frame_dim]` are the
    /// sequences' RAW features (required exactly for such a model, `None` otherwise), embedded
    /// on the device by `embed_frames` (a null sequence has zero prosody and zero features, so
    /// its frames get `embed_frames.bias`). The CPU equivalent is
    /// `Mdm::forward_with_frames(x_t, t, prosody, Some(Mdm::frame_embedding(frames)))`.
    pub fn forward_with_frame_features(
        &mut self,
        x_t: ArrayView3<'_, f32>,
        t: usize,
        prosody: ArrayView2<'_, f32>,
        frames: Option<ArrayView3<'_, f32>>,
    ) -> Result<Array3<f32>> {
        let (b, n, dim) = x_t.dim();
        let cfg = &self.model.cfg;
        if dim != cfg.motion_dim || prosody.dim() != (b, cfg.prosody_dim) {
            return Err(Error::InvalidArgument(format!(
                "denoiser: x_t {:?} / prosody {:?}, expected [B, N, {}] / [B, {}]",
                x_t.shape(),
                prosody.shape(),
                cfg.motion_dim,
                cfg.prosody_dim
            )));
        }
        match (frames, cfg.frame_dim) {
            (None, 0) => {}
            (Some(f), fd) if fd > 0 && f.dim() == (b, n, fd) => {}
            (f, fd) => return Err(frame_shape_error(f.map(|f| f.shape().to_vec()), b, n, fd)),
        }
        let feats = frames.iter().flat_map(|f| f.iter());
        if !x_t.iter().chain(prosody.iter()).chain(feats).all(|v| v.is_finite()) {
            return Err(Error::Core(s2m_core::Error::NonFinite("denoiser input".into())));
        }
        let shape = Shape {
            batch: b,
            seqs: b,
            frames: n,
        };
        self.ensure(shape)?;
        let x: Vec<f32> = x_t.iter().copied().collect();
        let p: Vec<f32> = prosody.iter().copied().collect();
        let f: Option<Vec<f32>> = frames.map(|f| f.iter().copied().collect());
        self.write_inputs(&x, &p, f.as_deref())?;
        self.ctx.scoped("denoiser forward", || -> Result<()> {
            let mut enc = self
                .ctx
                .device()
                .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("forward") });
            self.encode_per_call(&mut enc)?;
            self.encode(&mut enc, t, false)?;
            self.ctx.submit(enc.finish());
            Ok(())
        })??;
        let ws = self
            .ws
            .as_ref()
            .ok_or_else(|| Error::InvalidArgument("no workspace".into()))?;
        let all = self.ctx.read_f32("x0", &ws.buffers.x0, 0, shape.rows() * dim)?;
        let len = n + 1;
        let mut out = Vec::with_capacity(b * n * dim);
        for s in 0..b {
            out.extend_from_slice(&all[(s * len + 1) * dim..(s + 1) * len * dim]);
        }
        Array3::from_shape_vec((b, n, dim), out).map_err(|e| Error::InvalidArgument(e.to_string()))
    }

    /// Benchmark hook: run one denoiser forward at timestep `t` on whatever the workspace holds,
    /// and wait for the device. No readback. (The guided step — uniform and noise writes,
    /// forward, CFG + update — is `GpuSampler::bench_step`, feature `testing`.)
    pub fn run_resident(&self, t: usize) -> Result<()> {
        self.ctx.scoped("resident forward", || -> Result<()> {
            let mut enc = self
                .ctx
                .device()
                .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                    label: Some("resident"),
                });
            self.encode(&mut enc, t, false)?;
            self.ctx.submit(enc.finish());
            Ok(())
        })??;
        self.ctx.wait()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use s2m_core::testing::{denoiser_config, frame_denoiser_config};

    fn shape(batch: usize, guided: bool, frames: usize) -> Shape {
        Shape {
            batch,
            seqs: if guided { 2 * batch } else { batch },
            frames,
        }
    }

    #[test]
    fn every_buffer_is_checked_against_the_binding_limit() {
        // d 32: x0 (rows × 129) is the largest buffer, larger than qkv (rows × 96) and ff.
        let cfg = denoiser_config(32, 2, 1, 64, 16);
        let limits = wgpu::Limits::default(); // 128 MiB binding, 256 MiB buffer
        let big = shape(27, true, 4999); // x0 = 54 · 5000 · 129 · 4 = 139.3 MB > 134.2 MB
        let s = Sizes::of(&cfg, big);
        assert!(s.qkv * 4 < 134_217_728 && s.x0 * 4 > 134_217_728);
        let e = check_limits(&cfg, big, &limits, MatmulTile::LARGE).unwrap_err();
        assert!(matches!(e, Error::Unsupported(_)), "{e}");
        assert!(e.to_string().contains("buffer x0"), "{e}");
        assert!(check_limits(&cfg, shape(26, true, 4999), &limits, MatmulTile::LARGE).is_ok());
        // max_buffer_size below the binding limit is honoured too
        let small = wgpu::Limits {
            max_buffer_size: 1 << 20,
            ..wgpu::Limits::default()
        };
        // x0 = 16 · 301 · 129 · 4 = 2.5 MB > 1 MiB
        let e = check_limits(&cfg, shape(8, true, 300), &small, MatmulTile::LARGE).unwrap_err();
        assert!(e.to_string().contains("max_buffer_size 1048576"), "{e}");
        // wide ff: ff is the largest (10 010 rows × 4096 × 4 = 164 MB)
        let cfg = denoiser_config(512, 4, 1, 4096, 16);
        let e = check_limits(&cfg, shape(5, true, 1000), &limits, MatmulTile::LARGE).unwrap_err();
        assert!(e.to_string().contains("buffer ff"), "{e}");
        // frame features: feats is the largest (300 frames × 200 000 values × 4 = 240 MB)
        let cfg = frame_denoiser_config(32, 2, 1, 64, 16, "mfa+energy", 200_000);
        let e = check_limits(&cfg, shape(1, true, 300), &limits, MatmulTile::LARGE).unwrap_err();
        assert!(e.to_string().contains("buffer feats"), "{e}");
        let cfg = frame_denoiser_config(32, 2, 1, 64, 16, "mfa+energy", 50);
        assert!(check_limits(&cfg, shape(1, true, 300), &limits, MatmulTile::LARGE).is_ok());
    }

    #[test]
    fn matmul_grid_is_checked_against_the_workgroup_limit() {
        let cfg = denoiser_config(32, 2, 1, 64, 16);
        let huge = wgpu::Limits {
            max_storage_buffer_binding_size: 1 << 40,
            max_buffer_size: 1 << 40,
            ..wgpu::Limits::default()
        };
        // rows = 840 · 5000 = 4.2 M > 65535 · 64 = 4 194 240: the matmul grid's y is 65625
        let e = check_limits(&cfg, shape(420, true, 4999), &huge, MatmulTile::LARGE).unwrap_err();
        assert!(matches!(e, Error::Unsupported(_)), "{e}");
        assert!(
            e.to_string().contains("matmul") && e.to_string().contains("65535"),
            "{e}"
        );
        // 838 · 5000 = 4.19 M rows: fits
        assert!(check_limits(&cfg, shape(419, true, 4999), &huge, MatmulTile::LARGE).is_ok());
        // attention's sequence dimension
        let e = check_limits(&cfg, shape(40_000, true, 1), &huge, MatmulTile::LARGE).unwrap_err();
        assert!(e.to_string().contains("attention"), "{e}");
    }
}
