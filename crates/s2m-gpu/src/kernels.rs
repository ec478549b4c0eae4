//! Compiled pipelines, their bind-group layouts and their parameter structs — built once per
//! [`crate::GpuContext`].
//!
//! Binding convention of every kernel: binding 0 is the kernel's parameter uniform, bindings
//! 1.. are storage buffers in the order the shader's header comment lists them. A
//! [`Dispatch`] is one recorded kernel launch (pipeline + bind group + workgroup counts);
//! the denoiser forward and the sampling step are plain lists of them, built when activations
//! are allocated and replayed every step.

use crate::shaders;

/// Matmul workgroup threads along the output columns (`WG_X` override).
pub const MATMUL_WG_X: u32 = 16;
/// Matmul workgroup threads along the output rows (`WG_Y` override).
pub const MATMUL_WG_Y: u32 = 16;
/// Matmul register block (the shader's `TM` = `TN` constants).
pub const MATMUL_REG: u32 = 4;
/// Output tile rows of one matmul workgroup.
pub const MATMUL_BM: u32 = MATMUL_WG_Y * MATMUL_REG;
/// Output tile columns of one matmul workgroup.
pub const MATMUL_BN: u32 = MATMUL_WG_X * MATMUL_REG;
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
    pub _pad0: u32,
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

/// `activations.wgsl` parameters.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct ElementwiseParams {
    pub len: u32,
    pub _pad0: u32,
    pub _pad1: u32,
    pub _pad2: u32,
}

/// `peak.wgsl` parameters.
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
    Embed,
    Step,
    Erf,
    Gelu,
    Silu,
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
    step_fam: Family,
    step: wgpu::ComputePipeline,
    act_fam: Family,
    erf: wgpu::ComputePipeline,
    gelu: wgpu::ComputePipeline,
    silu: wgpu::ComputePipeline,
    peak_fam: Family,
    peak: wgpu::ComputePipeline,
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
    /// Compile every shader and build every pipeline (call inside an error scope).
    pub fn new(device: &wgpu::Device) -> Self {
        use Access::{Read, ReadWrite};
        let (matmul_fam, pl) = family(device, "matmul", &[Read, Read, Read, ReadWrite]);
        let m = shaders::MATMUL.module(device);
        let wg = [("WG_X", f64::from(MATMUL_WG_X)), ("WG_Y", f64::from(MATMUL_WG_Y))];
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

        let (step_fam, pl) = family(device, "step", &[Read, Read, ReadWrite]);
        let m = shaders::STEP.module(device);
        let step = pipeline(device, &pl, &m, "step", "main", &flat);

        let (act_fam, pl) = family(device, "activations", &[ReadWrite]);
        let m = shaders::ACTIVATIONS.module(device);
        let erf = pipeline(device, &pl, &m, "erf", "erf_map", &flat);
        let gelu = pipeline(device, &pl, &m, "gelu", "gelu_map", &flat);
        let silu = pipeline(device, &pl, &m, "silu", "silu_map", &flat);

        let (peak_fam, pl) = family(device, "peak", &[ReadWrite]);
        let m = shaders::PEAK.module(device);
        let peak = pipeline(device, &pl, &m, "peak", "main", &flat);

        Self {
            matmul_fam,
            matmul,
            attention_fam,
            attention,
            layernorm_fam,
            layernorm,
            embed_fam,
            embed,
            step_fam,
            step,
            act_fam,
            erf,
            gelu,
            silu,
            peak_fam,
            peak,
        }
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
            Kernel::Embed => &self.embed,
            Kernel::Step => &self.step,
            Kernel::Erf => &self.erf,
            Kernel::Gelu => &self.gelu,
            Kernel::Silu => &self.silu,
            Kernel::Peak => &self.peak,
        }
    }

    fn layout(&self, kernel: Kernel) -> &wgpu::BindGroupLayout {
        match kernel {
            Kernel::Matmul { .. } => &self.matmul_fam.layout,
            Kernel::Attention { .. } => &self.attention_fam.layout,
            Kernel::LayerNorm => &self.layernorm_fam.layout,
            Kernel::Embed => &self.embed_fam.layout,
            Kernel::Step => &self.step_fam.layout,
            Kernel::Erf | Kernel::Gelu | Kernel::Silu => &self.act_fam.layout,
            Kernel::Peak => &self.peak_fam.layout,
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

/// Workgroup counts of a matmul producing `[m, n]`.
pub fn matmul_groups(m: usize, n: usize) -> [u32; 3] {
    [(n as u32).div_ceil(MATMUL_BN), (m as u32).div_ceil(MATMUL_BM), 1]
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
        assert_eq!(matmul_groups(1, 1), [1, 1, 1]);
        assert_eq!(matmul_groups(65, 129), [3, 2, 1]);
        assert_eq!(flat_groups(0, 256), [1, 1, 1]);
        assert_eq!(flat_groups(257, 256), [2, 1, 1]);
        let g = flat_groups(70_000 * 256, 256);
        assert!(g[0] as u64 * g[1] as u64 >= 70_000 && g[0] <= 65535);
    }
}
