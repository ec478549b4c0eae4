//! The WGSL kernels, registered in one place.
//!
//! Each kernel family is one static file in the workspace's `shaders/` directory, opening
//! with a comment on its bindings, parameters and dispatch geometry. `math.wgsl` (erf, GELU,
//! SiLU) has no entry points; it is prepended to the programs that use it. Tunables are WGSL
//! `override` constants, set at pipeline creation ([`crate::kernels`]).

/// Shared scalar functions (erf, exact GELU, SiLU, the `activate` epilogue selector).
pub const MATH: &str = include_str!("../../../shaders/math.wgsl");

/// One WGSL program: its name, its file and the source parts concatenated in order.
#[derive(Clone, Copy, Debug)]
pub struct Shader {
    /// Short name (also the pipeline label prefix).
    pub name: &'static str,
    /// The file under `shaders/` this program's kernel lives in.
    pub file: &'static str,
    /// Source parts, concatenated (library parts first).
    pub parts: &'static [&'static str],
}

impl Shader {
    /// The full WGSL source.
    pub fn source(&self) -> String {
        self.parts.concat()
    }

    /// Compile into a shader module on `device` (validation errors surface through the
    /// caller's error scope).
    pub fn module(&self, device: &wgpu::Device) -> wgpu::ShaderModule {
        device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some(self.name),
            source: wgpu::ShaderSource::Wgsl(self.source().into()),
        })
    }
}

/// Tiled, register-blocked `y = act(x·w + b)`.
pub const MATMUL: Shader = Shader {
    name: "matmul",
    file: "shaders/matmul.wgsl",
    parts: &[MATH, include_str!("../../../shaders/matmul.wgsl")],
};
/// Fused multi-head attention core (QKᵀ·scale, online softmax, ·V).
pub const ATTENTION: Shader = Shader {
    name: "attention",
    file: "shaders/attention.wgsl",
    parts: &[include_str!("../../../shaders/attention.wgsl")],
};
/// Residual add + LayerNorm, in place.
pub const LAYERNORM: Shader = Shader {
    name: "layernorm",
    file: "shaders/layernorm.wgsl",
    parts: &[include_str!("../../../shaders/layernorm.wgsl")],
};
/// Condition token + frame embeddings + positional encoding → the transformer input.
pub const EMBED: Shader = Shader {
    name: "embed",
    file: "shaders/embed.wgsl",
    parts: &[include_str!("../../../shaders/embed.wgsl")],
};
/// CFG combine + DDPM/DDIM update.
pub const STEP: Shader = Shader {
    name: "step",
    file: "shaders/step.wgsl",
    parts: &[include_str!("../../../shaders/step.wgsl")],
};
/// Element-wise erf / GELU / SiLU (the parity tests' kernels; feature `testing`).
#[cfg(feature = "testing")]
pub const ACTIVATIONS: Shader = Shader {
    name: "activations",
    file: "shaders/activations.wgsl",
    parts: &[MATH, include_str!("../../../shaders/activations.wgsl")],
};
/// FMA-throughput probe (performance report only; feature `testing`).
#[cfg(feature = "testing")]
pub const PEAK: Shader = Shader {
    name: "peak",
    file: "shaders/peak.wgsl",
    parts: &[include_str!("../../../shaders/peak.wgsl")],
};

/// Every program, for validation.
#[cfg(feature = "testing")]
pub const ALL: &[Shader] = &[MATMUL, ATTENTION, LAYERNORM, EMBED, STEP, ACTIVATIONS, PEAK];
/// Every program inference uses.
#[cfg(not(feature = "testing"))]
pub const ALL: &[Shader] = &[MATMUL, ATTENTION, LAYERNORM, EMBED, STEP];
