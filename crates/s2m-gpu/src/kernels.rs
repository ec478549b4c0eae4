//! Compiled pipelines, their bind-group layouts and their parameter structs — built once per
//! [`crate::GpuContext`].
//!
//! Binding convention of every kernel: binding 0 is the kernel's parameter uniform, bindings
//! 1.. are storage buffers in the order the shader's header comment lists them. A
//! [`Dispatch`] is one recorded kernel launch (pipeline + bind group + workgroup counts);
//! the denoiser forward and the sampling step are plain lists of them, built when activations
//! are allocated and replayed every step.

use crate::shaders;

/// Matmul register block (the shader's `TM` = `TN` constants): every thread computes a
/// `MATMUL_REG × MATMUL_REG` block of outputs.
pub const MATMUL_REG: u32 = 4;
/// The matmul slab depth staged in workgroup memory per iteration (the shader's `BK`).
pub const MATMUL_BK: u32 = 16;

/// The matmul tile: threads per workgroup along the output columns (`wg_x`, the shader's `WG_X`
/// override) and rows (`wg_y`, `WG_Y`). A workgroup covers `bm() × bn()` = `(4·wg_y) × (4·wg_x)`
/// outputs. Every tile accumulates each output over k in the same order, so all tiles give
/// bit-identical results (a test checks it); they differ only in speed.
///
/// Chosen per adapter by [`MatmulTile::for_adapter`], or forced with the `S2M_GPU_MATMUL_TILE`
/// variable (`WGXxWGY`, e.g. `8x8`; see [`MatmulTile::parse`]), which
/// `cargo run --release -p s2m-gpu --example report` sweeps to measure a card.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MatmulTile {
    pub wg_x: u32,
    pub wg_y: u32,
}

impl MatmulTile {
    /// 256 threads, a 64 × 64 output tile: desktop GPUs (the default).
    pub const LARGE: MatmulTile = MatmulTile { wg_x: 16, wg_y: 16 };
    /// 128 threads, 32 rows × 64 columns.
    pub const WIDE: MatmulTile = MatmulTile { wg_x: 16, wg_y: 8 };
    /// 64 threads, a 32 × 32 output tile: mobile GPUs and small limits.
    pub const SMALL: MatmulTile = MatmulTile { wg_x: 8, wg_y: 8 };
    /// Every tile the kernels are built and tested for, largest first.
    pub const ALL: [MatmulTile; 4] = [
        MatmulTile::LARGE,
        MatmulTile::WIDE,
        MatmulTile { wg_x: 8, wg_y: 16 },
        MatmulTile::SMALL,
    ];

    /// Output tile rows of one workgroup.
    pub fn bm(self) -> u32 {
        self.wg_y * MATMUL_REG
    }

    /// Output tile columns of one workgroup.
    pub fn bn(self) -> u32 {
        self.wg_x * MATMUL_REG
    }

    /// Threads per workgroup.
    pub fn invocations(self) -> u32 {
        self.wg_x * self.wg_y
    }

    /// Workgroup memory of one workgroup, bytes: the x slab (`bm × BK`) and the w slab
    /// (`BK × bn`) of f32.
    pub fn workgroup_bytes(self) -> u32 {
        4 * MATMUL_BK * (self.bm() + self.bn())
    }

    /// Whether the device `limits` can run this tile; `Err` says which limit it exceeds.
    pub fn check(self, limits: &wgpu::Limits) -> std::result::Result<(), String> {
        let mut over = Vec::new();
        if self.invocations() > limits.max_compute_invocations_per_workgroup {
            over.push(format!(
                "{} threads > max_compute_invocations_per_workgroup {}",
                self.invocations(),
                limits.max_compute_invocations_per_workgroup
            ));
        }
        if self.wg_x > limits.max_compute_workgroup_size_x {
            over.push(format!(
                "{} > max_compute_workgroup_size_x {}",
                self.wg_x, limits.max_compute_workgroup_size_x
            ));
        }
        if self.wg_y > limits.max_compute_workgroup_size_y {
            over.push(format!(
                "{} > max_compute_workgroup_size_y {}",
                self.wg_y, limits.max_compute_workgroup_size_y
            ));
        }
        if self.workgroup_bytes() > limits.max_compute_workgroup_storage_size {
            over.push(format!(
                "{} B of workgroup memory > max_compute_workgroup_storage_size {}",
                self.workgroup_bytes(),
                limits.max_compute_workgroup_storage_size
            ));
        }
        if over.is_empty() { Ok(()) } else { Err(over.join(", ")) }
    }

    /// Parse `WGXxWGY` (e.g. `16x16`, `8x8`): one of [`MatmulTile::ALL`].
    pub fn parse(s: &str) -> Option<MatmulTile> {
        let (x, y) = s.trim().split_once(['x', 'X', '×'])?;
        let tile = MatmulTile {
            wg_x: x.trim().parse().ok()?,
            wg_y: y.trim().parse().ok()?,
        };
        MatmulTile::ALL.contains(&tile).then_some(tile)
    }

    /// The tile for an adapter, and why. By vendor: mobile GPUs (Arm Mali, Qualcomm Adreno,
    /// Imagination PowerVR), whose cores run few threads per workgroup well and have little
    /// workgroup memory, get [`Self::SMALL`]; Intel GPUs [`Self::WIDE`] (128 threads); everything
    /// else (NVIDIA, AMD, Apple, software) [`Self::LARGE`]. Then the largest tile in
    /// [`Self::ALL`] not above that one which the `limits` allow. These are design choices from
    /// the vendors' published optimisation guides' workgroup-size advice, not measurements of
    /// ours: no hardware GPU was available to tune them (BENCHMARKS.md); the report example's
    /// sweep measures them on a real card.
    pub fn for_adapter(info: &wgpu::AdapterInfo, limits: &wgpu::Limits) -> (MatmulTile, String) {
        const ARM: u32 = 0x13B5;
        const QUALCOMM: u32 = 0x5143;
        const IMAGINATION: u32 = 0x1010;
        const INTEL: u32 = 0x8086;
        let (wanted, why) = match info.vendor {
            ARM | QUALCOMM | IMAGINATION => (MatmulTile::SMALL, "mobile GPU vendor"),
            INTEL => (MatmulTile::WIDE, "Intel GPU"),
            _ => (MatmulTile::LARGE, "default"),
        };
        let start = MatmulTile::ALL.iter().position(|&t| t == wanted).unwrap_or(0);
        for &t in &MatmulTile::ALL[start..] {
            if t.check(limits).is_ok() {
                let why = if t == wanted {
                    why.to_string()
                } else {
                    format!("{why}; {wanted} exceeds the adapter's limits")
                };
                return (t, why);
            }
        }
        (
            MatmulTile::SMALL,
            "no tile fits the limits; the smallest (the device will refuse it)".into(),
        )
    }
}

impl std::fmt::Display for MatmulTile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}x{} threads ({}×{} outputs)",
            self.wg_x,
            self.wg_y,
            self.bm(),
            self.bn()
        )
    }
}

/// Attention threads per workgroup (keys per softmax chunk; a power of two).
pub const ATTENTION_WG: u32 = 64;
/// Longest sequence `attention.wgsl`'s `main_resident` keeps in workgroup memory (its
/// `MAX_RESIDENT`); longer ones use the online-softmax entry point.
pub const ATTENTION_MAX_RESIDENT: usize = 2048;
/// Largest head width the attention kernel supports (its `MAX_HEAD_DIM`).
pub const MAX_HEAD_DIM: usize = 256;
/// LayerNorm threads per workgroup (a power of two).
pub const LAYERNORM_WG: u32 = 64;
/// Threads per workgroup of the flat element-wise kernels (embed, step, activations, peak).
pub const FLAT_WG: u32 = 256;

/// `matmul.wgsl` parameters.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct MatmulParams {
    pub m: u32,
    pub n: u32,
    pub k: u32,
    pub _pad: u32,
}

/// `attention.wgsl` parameters.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct AttentionParams {
    pub seqs: u32,
    pub len: u32,
    pub heads: u32,
    pub head_dim: u32,
    pub scale: f32,
    /// The denoiser's `attn_window` (0: no mask; `s2m_core::ops::band_cut`).
    pub window: u32,
    pub _pad1: u32,
    pub _pad2: u32,
}

/// `layernorm.wgsl` parameters.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct LayerNormParams {
    pub rows: u32,
    pub d: u32,
    pub eps: f32,
    pub _pad: u32,
}

/// `embed.wgsl` parameters.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct EmbedParams {
    pub seqs: u32,
    pub batch: u32,
    pub frames: u32,
    pub d: u32,
}

/// `step.wgsl` parameters (see the shader header for the meaning of `c0..c4` per kind).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct StepParams {
    pub kind: u32,
    pub guided: u32,
    pub batch: u32,
    pub frames: u32,
    pub dim: u32,
    pub guidance: f32,
    pub c0: f32,
    pub c1: f32,
    pub c2: f32,
    pub c3: f32,
    pub c4: f32,
    /// 1-based index of the spaced step in loop order's terms: j + 1 for spaced step j. The
    /// kernel writes it into the overflow slot of x when an update is not finite.
    pub step: u32,
}

impl StepParams {
    /// The uniform for one step: the shape, CFG scale and the step's f32 scalars exactly as
    /// [`s2m_core::diffusion::step::coefs`] computed them.
    pub fn new(
        coefs: &s2m_core::diffusion::StepCoefs,
        guided: bool,
        guidance: f32,
        batch: usize,
        frames: usize,
        dim: usize,
    ) -> Self {
        use s2m_core::diffusion::StepCoefs;
        let (kind, c) = match *coefs {
            StepCoefs::Ddpm {
                coef1,
                coef2,
                noise_scale,
            } => (0, [coef1, coef2, noise_scale, 0.0, 0.0]),
            StepCoefs::Ddim {
                sqrt_recip_ab,
                sqrt_recipm1_ab,
                sqrt_ab_prev,
                dir_coef,
                sigma,
            } => (1, [sqrt_recip_ab, sqrt_recipm1_ab, sqrt_ab_prev, dir_coef, sigma]),
        };
        Self {
            kind,
            guided: u32::from(guided),
            batch: batch as u32,
            frames: frames as u32,
            dim: dim as u32,
            guidance,
            c0: c[0],
            c1: c[1],
            c2: c[2],
            c3: c[3],
            c4: c[4],
            step: 0,
        }
    }
}

/// `activations.wgsl` parameters (feature `testing`).
#[cfg(feature = "testing")]
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct ElementwiseParams {
    pub len: u32,
    pub _pad0: u32,
    pub _pad1: u32,
    pub _pad2: u32,
}

/// `peak.wgsl` parameters (feature `testing`).
#[cfg(feature = "testing")]
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct PeakParams {
    pub iters: u32,
    pub _pad0: u32,
    pub _pad1: u32,
    pub _pad2: u32,
}

/// The matmul epilogue (the shader's `ACT` override).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Act {
    /// `y = x·w + b`
    None,
    /// exact (erf) GELU
    Gelu,
    /// SiLU
    Silu,
}

/// Every kernel (entry point + overrides) this crate launches.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kernel {
    /// `matmul.wgsl` with epilogue `act`; `x4`: stage x with vec4 loads (requires k % 4 == 0,
    /// see [`Kernel::matmul`]).
    Matmul {
        act: Act,
        x4: bool,
    },
    /// `attention.wgsl`: `resident` = `main_resident` (len ≤ [`ATTENTION_MAX_RESIDENT`]), else
    /// the online-softmax `main` (see [`Kernel::attention`]).
    Attention {
        resident: bool,
    },
    LayerNorm,
    /// `embed.wgsl`: `frames` = `main_frames` (adds the frame embedding, for models with frame
    /// features; two more bindings), else `main` (MDM's input sequence).
    Embed {
        frames: bool,
    },
    Step,
    /// `activations.wgsl` (feature `testing`: the parity tests' element-wise erf/GELU/SiLU).
    #[cfg(feature = "testing")]
    Erf,
    #[cfg(feature = "testing")]
    Gelu,
    #[cfg(feature = "testing")]
    Silu,
    /// `peak.wgsl` (feature `testing`: the report's FMA-throughput probe).
    #[cfg(feature = "testing")]
    Peak,
}

impl Kernel {
    /// The attention variant for sequences of `len` keys: scores resident in workgroup memory
    /// when they fit, the online softmax otherwise.
    pub fn attention(len: usize) -> Self {
        Kernel::Attention {
            resident: len <= ATTENTION_MAX_RESIDENT,
        }
    }

    /// The matmul variant for inner dimension `k`: vec4 loads of x whenever k % 4 == 0 (rows of
    /// x start on a vec4 boundary then), scalar loads otherwise.
    pub fn matmul(act: Act, k: usize) -> Self {
        Kernel::Matmul {
            act,
            x4: k.is_multiple_of(4),
        }
    }
}

/// One recorded kernel launch.
#[derive(Debug)]
pub struct Dispatch {
    pub kernel: Kernel,
    pub bind_group: wgpu::BindGroup,
    pub groups: [u32; 3],
}

#[derive(Debug)]
struct Family {
    layout: wgpu::BindGroupLayout,
}

/// All pipelines and bind-group layouts (built once).
#[derive(Debug)]
pub struct Kernels {
    matmul_tile: MatmulTile,
    matmul_fam: Family,
    /// `[x4 as usize][act]`
    matmul: [[wgpu::ComputePipeline; 3]; 2],
    attention_fam: Family,
    /// `[online, resident]`
    attention: [wgpu::ComputePipeline; 2],
    layernorm_fam: Family,
    layernorm: wgpu::ComputePipeline,
    embed_fam: Family,
    embed: wgpu::ComputePipeline,
    embed_frames_fam: Family,
    embed_frames: wgpu::ComputePipeline,
    step_fam: Family,
    step: wgpu::ComputePipeline,
    #[cfg(feature = "testing")]
    test: TestKernels,
}

/// The kernels only tests and the report use (feature `testing`): not built for inference.
#[cfg(feature = "testing")]
#[derive(Debug)]
struct TestKernels {
    act_fam: Family,
    erf: wgpu::ComputePipeline,
    gelu: wgpu::ComputePipeline,
    silu: wgpu::ComputePipeline,
    peak_fam: Family,
    peak: wgpu::ComputePipeline,
}

#[cfg(feature = "testing")]
impl TestKernels {
    fn new(device: &wgpu::Device) -> Self {
        let flat = [("WG", f64::from(FLAT_WG))];
        let (act_fam, pl) = family(device, "activations", &[Access::ReadWrite]);
        let m = shaders::ACTIVATIONS.module(device);
        let erf = pipeline(device, &pl, &m, "erf", "erf_map", &flat);
        let gelu = pipeline(device, &pl, &m, "gelu", "gelu_map", &flat);
        let silu = pipeline(device, &pl, &m, "silu", "silu_map", &flat);
        let (peak_fam, pl) = family(device, "peak", &[Access::ReadWrite]);
        let m = shaders::PEAK.module(device);
        let peak = pipeline(device, &pl, &m, "peak", "main", &flat);
        Self {
            act_fam,
            erf,
            gelu,
            silu,
            peak_fam,
            peak,
        }
    }
}

/// Storage access of one binding after the uniform.
#[derive(Clone, Copy)]
enum Access {
    Read,
    ReadWrite,
}

fn family(device: &wgpu::Device, label: &str, storages: &[Access]) -> (Family, wgpu::PipelineLayout) {
    let mut entries = vec![wgpu::BindGroupLayoutEntry {
        binding: 0,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }];
    for (i, a) in storages.iter().enumerate() {
        entries.push(wgpu::BindGroupLayoutEntry {
            binding: i as u32 + 1,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Storage {
                    read_only: matches!(a, Access::Read),
                },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        });
    }
    let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some(label),
        entries: &entries,
    });
    let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some(label),
        bind_group_layouts: &[Some(&layout)],
        immediate_size: 0,
    });
    (Family { layout }, pl)
}

fn pipeline(
    device: &wgpu::Device,
    layout: &wgpu::PipelineLayout,
    module: &wgpu::ShaderModule,
    label: &str,
    entry: &str,
    constants: &[(&str, f64)],
) -> wgpu::ComputePipeline {
    device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some(label),
        layout: Some(layout),
        module,
        entry_point: Some(entry),
        compilation_options: wgpu::PipelineCompilationOptions {
            constants,
            zero_initialize_workgroup_memory: false,
        },
        cache: None,
    })
}

impl Kernels {
    /// Compile every shader and build every pipeline (call inside an error scope), the matmuls
    /// with `matmul_tile` (check it against the limits first: [`MatmulTile::check`]).
    pub fn new(device: &wgpu::Device, matmul_tile: MatmulTile) -> Self {
        use Access::{Read, ReadWrite};
        let (matmul_fam, pl) = family(device, "matmul", &[Read, Read, Read, ReadWrite]);
        let m = shaders::MATMUL.module(device);
        let wg = [
            ("WG_X", f64::from(matmul_tile.wg_x)),
            ("WG_Y", f64::from(matmul_tile.wg_y)),
        ];
        let mm = |act: f64, x4: bool, label: &str| {
            let x4 = ("X4", if x4 { 1.0 } else { 0.0 });
            pipeline(device, &pl, &m, label, "main", &[wg[0], wg[1], ("ACT", act), x4])
        };
        let matmul = [false, true].map(|x4| {
            [
                mm(0.0, x4, "matmul"),
                mm(1.0, x4, "matmul+gelu"),
                mm(2.0, x4, "matmul+silu"),
            ]
        });

        let (attention_fam, pl) = family(device, "attention", &[Read, ReadWrite]);
        let m = shaders::ATTENTION.module(device);
        let wg = [("WG", f64::from(ATTENTION_WG))];
        let attention = [
            pipeline(device, &pl, &m, "attention (online)", "main", &wg),
            pipeline(device, &pl, &m, "attention (resident)", "main_resident", &wg),
        ];

        let (layernorm_fam, pl) = family(device, "layernorm", &[ReadWrite, Read, Read, Read]);
        let m = shaders::LAYERNORM.module(device);
        let layernorm = pipeline(device, &pl, &m, "layernorm", "main", &[("WG", f64::from(LAYERNORM_WG))]);

        let flat = [("WG", f64::from(FLAT_WG))];
        let (embed_fam, pl) = family(device, "embed", &[Read, Read, Read, Read, ReadWrite]);
        let m = shaders::EMBED.module(device);
        let embed = pipeline(device, &pl, &m, "embed", "main", &flat);
        let storages = [Read, Read, Read, Read, ReadWrite, Read, Read];
        let (embed_frames_fam, pl) = family(device, "embed+frames", &storages);
        let embed_frames = pipeline(device, &pl, &m, "embed+frames", "main_frames", &flat);

        let (step_fam, pl) = family(device, "step", &[Read, Read, ReadWrite]);
        let m = shaders::STEP.module(device);
        let step = pipeline(device, &pl, &m, "step", "main", &flat);

        Self {
            matmul_tile,
            matmul_fam,
            matmul,
            attention_fam,
            attention,
            layernorm_fam,
            layernorm,
            embed_fam,
            embed,
            embed_frames_fam,
            embed_frames,
            step_fam,
            step,
            #[cfg(feature = "testing")]
            test: TestKernels::new(device),
        }
    }

    /// The matmul tile the pipelines were built with.
    pub fn matmul_tile(&self) -> MatmulTile {
        self.matmul_tile
    }

    /// Workgroup counts of a matmul producing `[m, n]` with this tile.
    pub fn matmul_groups(&self, m: usize, n: usize) -> [u32; 3] {
        matmul_groups(self.matmul_tile, m, n)
    }

    /// The pipeline of `kernel`.
    pub fn pipeline(&self, kernel: Kernel) -> &wgpu::ComputePipeline {
        match kernel {
            Kernel::Matmul { act, x4 } => {
                let a = match act {
                    Act::None => 0,
                    Act::Gelu => 1,
                    Act::Silu => 2,
                };
                &self.matmul[usize::from(x4)][a]
            }
            Kernel::Attention { resident } => &self.attention[usize::from(resident)],
            Kernel::LayerNorm => &self.layernorm,
            Kernel::Embed { frames: false } => &self.embed,
            Kernel::Embed { frames: true } => &self.embed_frames,
            Kernel::Step => &self.step,
            #[cfg(feature = "testing")]
            Kernel::Erf => &self.test.erf,
            #[cfg(feature = "testing")]
            Kernel::Gelu => &self.test.gelu,
            #[cfg(feature = "testing")]
            Kernel::Silu => &self.test.silu,
            #[cfg(feature = "testing")]
            Kernel::Peak => &self.test.peak,
        }
    }

    fn layout(&self, kernel: Kernel) -> &wgpu::BindGroupLayout {
        match kernel {
            Kernel::Matmul { .. } => &self.matmul_fam.layout,
            Kernel::Attention { .. } => &self.attention_fam.layout,
            Kernel::LayerNorm => &self.layernorm_fam.layout,
            Kernel::Embed { frames: false } => &self.embed_fam.layout,
            Kernel::Embed { frames: true } => &self.embed_frames_fam.layout,
            Kernel::Step => &self.step_fam.layout,
            #[cfg(feature = "testing")]
            Kernel::Erf | Kernel::Gelu | Kernel::Silu => &self.test.act_fam.layout,
            #[cfg(feature = "testing")]
            Kernel::Peak => &self.test.peak_fam.layout,
        }
    }

    /// A bind group for `kernel`: binding 0 = `uniform`, bindings 1.. = `storages` in order.
    pub fn bind(
        &self,
        device: &wgpu::Device,
        kernel: Kernel,
        uniform: &wgpu::Buffer,
        storages: &[&wgpu::Buffer],
    ) -> wgpu::BindGroup {
        let mut entries = vec![wgpu::BindGroupEntry {
            binding: 0,
            resource: uniform.as_entire_binding(),
        }];
        for (i, b) in storages.iter().enumerate() {
            entries.push(wgpu::BindGroupEntry {
                binding: i as u32 + 1,
                resource: b.as_entire_binding(),
            });
        }
        device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("s2m-gpu bind group"),
            layout: self.layout(kernel),
            entries: &entries,
        })
    }

    /// Record `dispatches` into one compute pass of `encoder`.
    pub fn encode<'a>(&self, encoder: &mut wgpu::CommandEncoder, dispatches: impl IntoIterator<Item = &'a Dispatch>) {
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("s2m-gpu"),
            timestamp_writes: None,
        });
        for d in dispatches {
            pass.set_pipeline(self.pipeline(d.kernel));
            pass.set_bind_group(0, &d.bind_group, &[]);
            pass.dispatch_workgroups(d.groups[0], d.groups[1], d.groups[2]);
        }
    }
}

/// Workgroup counts of a matmul producing `[m, n]` with `tile`.
pub fn matmul_groups(tile: MatmulTile, m: usize, n: usize) -> [u32; 3] {
    [(n as u32).div_ceil(tile.bn()), (m as u32).div_ceil(tile.bm()), 1]
}

/// Workgroup counts `(x, y, 1)` covering `items` work items of `per_group` each, folded into
/// two dimensions so no count exceeds 65535 (the kernels compute `y·num_workgroups.x + x`).
pub fn flat_groups(items: usize, per_group: u32) -> [u32; 3] {
    let groups = (items as u64).div_ceil(u64::from(per_group)).max(1);
    if groups <= 65535 {
        [groups as u32, 1, 1]
    } else {
        [65535, groups.div_ceil(65535) as u32, 1]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn geometry() {
        assert_eq!(matmul_groups(MatmulTile::LARGE, 1, 1), [1, 1, 1]);
        assert_eq!(matmul_groups(MatmulTile::LARGE, 65, 129), [3, 2, 1]);
        assert_eq!(matmul_groups(MatmulTile::SMALL, 65, 129), [5, 3, 1]);
        assert_eq!(matmul_groups(MatmulTile::WIDE, 65, 129), [3, 3, 1]);
        assert_eq!(flat_groups(0, 256), [1, 1, 1]);
        assert_eq!(flat_groups(257, 256), [2, 1, 1]);
        let g = flat_groups(70_000 * 256, 256);
        assert!(g[0] as u64 * g[1] as u64 >= 70_000 && g[0] <= 65535);
    }

    #[test]
    fn tiles_parse_check_and_choose() {
        assert_eq!(MatmulTile::parse("16x16"), Some(MatmulTile::LARGE));
        assert_eq!(MatmulTile::parse(" 8X8 "), Some(MatmulTile::SMALL));
        assert_eq!(MatmulTile::parse("16x8"), Some(MatmulTile::WIDE));
        for bad in ["", "16", "x8", "7x7", "32x32", "16x16x1", "-8x8"] {
            assert_eq!(MatmulTile::parse(bad), None, "{bad:?}");
        }
        // 16 × 16: 256 threads, (64 + 64) × 16 × 4 B = 8 KiB of workgroup memory
        assert_eq!(
            (MatmulTile::LARGE.invocations(), MatmulTile::LARGE.workgroup_bytes()),
            (256, 8192)
        );
        let webgpu = wgpu::Limits::default();
        assert!(MatmulTile::ALL.iter().all(|t| t.check(&webgpu).is_ok()));
        let small = wgpu::Limits {
            max_compute_invocations_per_workgroup: 128,
            ..wgpu::Limits::default()
        };
        let err = MatmulTile::LARGE.check(&small).unwrap_err();
        assert!(
            err.contains("256 threads > max_compute_invocations_per_workgroup 128"),
            "{err}"
        );

        let info = |vendor: u32| wgpu::AdapterInfo {
            vendor,
            ..wgpu::AdapterInfo::new(wgpu::DeviceType::DiscreteGpu, wgpu::Backend::Vulkan)
        };
        assert_eq!(MatmulTile::for_adapter(&info(0x10DE), &webgpu).0, MatmulTile::LARGE);
        assert_eq!(MatmulTile::for_adapter(&info(0x13B5), &webgpu).0, MatmulTile::SMALL);
        assert_eq!(MatmulTile::for_adapter(&info(0x8086), &webgpu).0, MatmulTile::WIDE);
        // NVIDIA under a 128-thread limit: the largest tile that fits, and the reason says so
        let (t, why) = MatmulTile::for_adapter(&info(0x10DE), &small);
        assert_eq!(t, MatmulTile::WIDE);
        assert!(why.contains("exceeds the adapter's limits"), "{why}");
    }
}
