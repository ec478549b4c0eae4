//! GPU plumbing in one place: adapter choice, device, error scopes, submission and readback.
//!
//! A [`GpuContext`] is created once ([`GpuContext::new`]) or wraps a device handed in from
//! outside ([`GpuContext::from_device`]); it owns the compiled [`Kernels`] (pipelines and
//! bind-group layouts are built exactly once per context). Every `queue.submit` of this crate
//! goes through [`GpuContext::submit`] and every readback through [`GpuContext::read_f32`], so
//! [`GpuContext::counters`] sees all traffic (the sampler's stats are built on it).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use wgpu::util::DeviceExt as _;

use crate::kernels::{Kernels, MatmulTile};
use crate::{Error, Result};

/// Which adapters may be chosen.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[non_exhaustive]
pub enum AdapterPolicy {
    /// Only hardware GPUs (discrete, integrated, virtual). The default: a software rasterizer
    /// (llvmpipe/lavapipe, SwiftShader, WARP) runs the denoiser ~75× slower than the CPU path.
    #[default]
    HardwareOnly,
    /// Hardware preferred, but a software adapter (`DeviceType::Cpu`) is accepted — for tests
    /// and CI on machines without a GPU.
    AllowSoftware,
}

/// Whether an adapter is a software implementation (llvmpipe/lavapipe, SwiftShader, WARP).
pub fn is_software(info: &wgpu::AdapterInfo) -> bool {
    let name = info.name.to_lowercase();
    info.device_type == wgpu::DeviceType::Cpu
        || ["llvmpipe", "lavapipe", "swiftshader", "basic render"]
            .iter()
            .any(|s| name.contains(s))
}

/// Elements actually allocated for a storage buffer of `len` f32: at least one vec4, rounded up
/// to a whole number of vec4s (16 bytes). Kernels may therefore bind any storage buffer as
/// `array<vec4<f32>>` (`matmul.wgsl` does) without a partial last element, and wgpu never sees
/// a zero-sized binding.
pub fn storage_len(len: usize) -> usize {
    len.max(1).div_ceil(4) * 4
}

fn type_rank(t: wgpu::DeviceType) -> u32 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 4,
        wgpu::DeviceType::IntegratedGpu => 3,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 1,
        wgpu::DeviceType::Cpu => 0,
    }
}

fn describe(info: &wgpu::AdapterInfo) -> String {
    format!("{:?} {:?} on {:?}", info.name, info.device_type, info.backend)
}

/// Choose among `infos` (pure, so it is testable without a GPU): filter by `name_filter`
/// (case-insensitive substring, the `WGPU_ADAPTER_NAME` convention), drop software adapters
/// unless `policy` allows them, then take the best device type (discrete > integrated >
/// virtual > other > cpu; the first of equals). Returns the index and the reason for the choice.
pub fn select_adapter(
    infos: &[wgpu::AdapterInfo],
    policy: AdapterPolicy,
    name_filter: Option<&str>,
) -> Result<(usize, String)> {
    let all: Vec<String> = infos.iter().map(describe).collect();
    if infos.is_empty() {
        return Err(Error::NoAdapter(
            "wgpu found no adapters (no Vulkan/Metal/DX12 driver; install mesa-vulkan-drivers for lavapipe)".into(),
        ));
    }
    let wanted = name_filter.map(str::to_lowercase);
    let named: Vec<usize> = (0..infos.len())
        .filter(|&i| {
            wanted
                .as_ref()
                .is_none_or(|w| infos[i].name.to_lowercase().contains(w.as_str()))
        })
        .collect();
    if named.is_empty() {
        return Err(Error::NoAdapter(format!(
            "WGPU_ADAPTER_NAME={:?} matches none of [{}]",
            name_filter.unwrap_or(""),
            all.join(", ")
        )));
    }
    let usable: Vec<usize> = named
        .iter()
        .copied()
        .filter(|&i| policy == AdapterPolicy::AllowSoftware || !is_software(&infos[i]))
        .collect();
    let Some(&best) = usable
        .iter()
        .max_by_key(|&&i| (type_rank(infos[i].device_type), std::cmp::Reverse(i)))
    else {
        return Err(Error::NoAdapter(format!(
            "only software adapters found ([{}]) and the policy is HardwareOnly; they are used only when asked for (AdapterPolicy::AllowSoftware, `s2m --device gpu`), and are slower than the CPU path",
            all.join(", ")
        )));
    };
    let mut why = match &wanted {
        Some(_) => format!("matches WGPU_ADAPTER_NAME={:?}", name_filter.unwrap_or("")),
        None => "best device type".to_string(),
    };
    if is_software(&infos[best]) {
        why.push_str(
            "; software adapter allowed by AdapterPolicy::AllowSoftware (expect it to be slower than the CPU path)",
        );
    }
    why.push_str(&format!(" (candidates: [{}])", all.join(", ")));
    Ok((best, why))
}

/// Traffic counters of a context (monotonic; take differences).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counters {
    /// `queue.submit` calls.
    pub submits: u64,
    /// Buffer readbacks (map → copy → unmap).
    pub readbacks: u64,
    /// Bytes copied back to the host.
    pub bytes_read_back: u64,
}

#[derive(Debug, Default)]
struct AtomicCounters {
    submits: AtomicU64,
    readbacks: AtomicU64,
    bytes_read_back: AtomicU64,
}

/// Device, queue, adapter description and the compiled kernels.
#[derive(Debug)]
pub struct GpuContext {
    device: wgpu::Device,
    queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    kernels: Kernels,
    counters: AtomicCounters,
    /// Errors raised outside any error scope (wgpu's default would panic).
    uncaptured: Arc<Mutex<Vec<String>>>,
}

impl GpuContext {
    /// Choose an adapter (`WGPU_BACKEND` restricts the backends, `WGPU_ADAPTER_NAME` selects by
    /// name, otherwise the best hardware device; software only with
    /// [`AdapterPolicy::AllowSoftware`]), create its device and compile the kernels. The choice
    /// and the reason are logged at info level and available from [`Self::adapter_info`].
    pub fn new(policy: AdapterPolicy) -> Result<Self> {
        let (device, queue, info) = open_device(policy)?;
        Self::from_device(device, queue, info)
    }

    /// [`Self::new`] with the matmul tile given instead of chosen (the report's tile sweep).
    pub fn with_matmul_tile(policy: AdapterPolicy, tile: MatmulTile) -> Result<Self> {
        let (device, queue, info) = open_device(policy)?;
        Self::from_device_with_tile(device, queue, info, tile)
    }

    /// Wrap a device created elsewhere (tests, or an application that owns its GPU). Installs an
    /// uncaptured-error handler that records errors instead of panicking, and compiles the
    /// kernels.
    ///
    /// The matmul tile is `S2M_GPU_MATMUL_TILE` when set (`16x16`, `16x8`, `8x16` or `8x8`; an
    /// invalid value or one over the device's limits is an error), else
    /// [`MatmulTile::for_adapter`]'s choice; the choice is logged at info level.
    pub fn from_device(device: wgpu::Device, queue: wgpu::Queue, info: wgpu::AdapterInfo) -> Result<Self> {
        let limits = device.limits();
        let (tile, why) = match std::env::var("S2M_GPU_MATMUL_TILE") {
            Ok(v) => {
                let tile = MatmulTile::parse(&v).ok_or_else(|| {
                    Error::InvalidArgument(format!(
                        "S2M_GPU_MATMUL_TILE={v:?}: expected one of 16x16, 16x8, 8x16, 8x8 (threads along columns x rows)"
                    ))
                })?;
                (tile, "S2M_GPU_MATMUL_TILE".to_string())
            }
            Err(_) => MatmulTile::for_adapter(&info, &limits),
        };
        log::info!("s2m-gpu: matmul tile {tile} ({why})");
        Self::from_device_with_tile(device, queue, info, tile)
    }

    /// [`Self::from_device`] with the matmul tile given (the report's sweep, tests).
    pub fn from_device_with_tile(
        device: wgpu::Device,
        queue: wgpu::Queue,
        info: wgpu::AdapterInfo,
        tile: MatmulTile,
    ) -> Result<Self> {
        tile.check(&device.limits())
            .map_err(|over| Error::Unsupported(format!("matmul tile {tile} on {}: {over}", info.name)))?;
        let uncaptured = Arc::new(Mutex::new(Vec::new()));
        let sink = Arc::clone(&uncaptured);
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            log::error!("s2m-gpu: uncaptured wgpu error: {e}");
            if let Ok(mut v) = sink.lock() {
                v.push(e.to_string());
            }
        }));
        let kernels = scoped_on(&device, "compiling kernels", || Kernels::new(&device, tile))?;
        Ok(Self {
            device,
            queue,
            info,
            kernels,
            counters: AtomicCounters::default(),
            uncaptured,
        })
    }

    /// The device.
    pub fn device(&self) -> &wgpu::Device {
        &self.device
    }

    /// The queue.
    pub fn queue(&self) -> &wgpu::Queue {
        &self.queue
    }

    /// The adapter in use.
    pub fn adapter_info(&self) -> &wgpu::AdapterInfo {
        &self.info
    }

    /// Whether the adapter is a software rasterizer.
    pub fn is_software(&self) -> bool {
        is_software(&self.info)
    }

    /// The compiled kernels.
    pub fn kernels(&self) -> &Kernels {
        &self.kernels
    }

    /// A snapshot of the traffic counters.
    pub fn counters(&self) -> Counters {
        Counters {
            submits: self.counters.submits.load(Ordering::Relaxed),
            readbacks: self.counters.readbacks.load(Ordering::Relaxed),
            bytes_read_back: self.counters.bytes_read_back.load(Ordering::Relaxed),
        }
    }

    /// Run `f` inside validation, out-of-memory and internal error scopes; the first error
    /// captured becomes this function's error, naming `context`.
    pub fn scoped<T>(&self, context: &str, f: impl FnOnce() -> T) -> Result<T> {
        let v = scoped_on(&self.device, context, f)?;
        self.take_uncaptured(context)?;
        Ok(v)
    }

    fn take_uncaptured(&self, context: &str) -> Result<()> {
        let mut errs = self.uncaptured.lock().map_err(|_| Error::Internal {
            context: context.into(),
            message: "uncaptured-error log poisoned".into(),
        })?;
        if let Some(first) = errs.first().cloned() {
            errs.clear();
            return Err(Error::Validation {
                context: format!("{context} (uncaptured)"),
                message: first,
            });
        }
        Ok(())
    }

    /// Submit one command buffer (every submit of this crate comes through here and is counted).
    pub fn submit(&self, cmd: wgpu::CommandBuffer) -> wgpu::SubmissionIndex {
        self.counters.submits.fetch_add(1, Ordering::Relaxed);
        self.queue.submit(Some(cmd))
    }

    /// Block until all submitted work is done.
    pub fn wait(&self) -> Result<()> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| Error::Readback {
                label: "device poll".into(),
                message: e.to_string(),
            })
    }

    /// A storage buffer initialised with `data` (usable as copy source and destination),
    /// zero-padded to a whole number of vec4s (see [`storage_len`]).
    pub fn storage_init(&self, label: &str, data: &[f32]) -> wgpu::Buffer {
        let len = storage_len(data.len());
        let padded;
        let data = if len == data.len() {
            data
        } else {
            padded = [data, &[0f32; 4][..len - data.len()]].concat();
            &padded[..]
        };
        self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some(label),
            contents: bytemuck::cast_slice(data),
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC,
        })
    }

    /// A zeroed storage buffer of `len` f32, rounded up as [`storage_len`] says.
    pub fn storage_zeroed(&self, label: &str, len: usize) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: (storage_len(len) * 4) as u64,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        })
    }

    /// A uniform buffer holding `value` (writable later with `queue.write_buffer`).
    pub fn uniform<T: bytemuck::Pod>(&self, label: &str, value: &T) -> wgpu::Buffer {
        self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some(label),
            contents: bytemuck::bytes_of(value),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        })
    }

    /// The one readback helper: copy `count` f32 starting at element `offset` of `src` into a
    /// staging buffer, submit, `map_async` → poll → copy out → unmap. Counted in
    /// [`Self::counters`].
    pub fn read_f32(&self, label: &str, src: &wgpu::Buffer, offset: usize, count: usize) -> Result<Vec<f32>> {
        if count == 0 {
            return Ok(Vec::new());
        }
        let bytes = (count * 4) as u64;
        let end = (offset + count) as u64 * 4;
        if end > src.size() {
            return Err(Error::InvalidArgument(format!(
                "reading back {label}: elements {offset}..{} exceed the buffer's {} bytes",
                offset + count,
                src.size()
            )));
        }
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("s2m-gpu readback staging"),
            size: bytes,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let out = self.scoped(&format!("reading back {label}"), || -> Result<Vec<f32>> {
            let mut enc = self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("readback"),
            });
            enc.copy_buffer_to_buffer(src, (offset * 4) as u64, &staging, 0, bytes);
            self.submit(enc.finish());
            let (tx, rx) = std::sync::mpsc::channel();
            staging.map_async(wgpu::MapMode::Read, .., move |r| {
                let _ = tx.send(r);
            });
            self.wait()?;
            let mapped = rx.recv().map_err(|e| Error::Readback {
                label: label.into(),
                message: e.to_string(),
            })?;
            mapped.map_err(|e| Error::Readback {
                label: label.into(),
                message: e.to_string(),
            })?;
            let view = staging.get_mapped_range(..).map_err(|e| Error::Readback {
                label: label.into(),
                message: e.to_string(),
            })?;
            let v: Vec<f32> = bytemuck::cast_slice(&view).to_vec();
            drop(view);
            staging.unmap();
            Ok(v)
        })??;
        self.counters.readbacks.fetch_add(1, Ordering::Relaxed);
        self.counters.bytes_read_back.fetch_add(bytes, Ordering::Relaxed);
        Ok(out)
    }
}

/// Run `f` inside error scopes on `device` (see [`GpuContext::scoped`]).
fn scoped_on<T>(device: &wgpu::Device, context: &str, f: impl FnOnce() -> T) -> Result<T> {
    let oom = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
    let internal = device.push_error_scope(wgpu::ErrorFilter::Internal);
    let validation = device.push_error_scope(wgpu::ErrorFilter::Validation);
    let v = f();
    let e_val = pollster::block_on(validation.pop());
    let e_int = pollster::block_on(internal.pop());
    let e_oom = pollster::block_on(oom.pop());
    if let Some(e) = e_val {
        return Err(Error::Validation {
            context: context.into(),
            message: one_line(&e.to_string()),
        });
    }
    if let Some(e) = e_int {
        return Err(Error::Internal {
            context: context.into(),
            message: one_line(&e.to_string()),
        });
    }
    if e_oom.is_some() {
        return Err(Error::OutOfMemory {
            context: context.into(),
        });
    }
    Ok(v)
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// Choose an adapter for `policy` and create its device with the adapter's own limits.
fn open_device(policy: AdapterPolicy) -> Result<(wgpu::Device, wgpu::Queue, wgpu::AdapterInfo)> {
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle().with_env());
    let backends = wgpu::Backends::from_env().unwrap_or(wgpu::Backends::all());
    let adapters = pollster::block_on(instance.enumerate_adapters(backends));
    let infos: Vec<wgpu::AdapterInfo> = adapters.iter().map(wgpu::Adapter::get_info).collect();
    let name = std::env::var("WGPU_ADAPTER_NAME").ok();
    let (index, why) = select_adapter(&infos, policy, name.as_deref())?;
    let adapter = &adapters[index];
    let info = infos[index].clone();
    log::info!("s2m-gpu: using adapter {} — {why}", describe(&info));
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("s2m-gpu"),
        required_features: wgpu::Features::empty(),
        // The adapter's own limits: large storage buffers for long clips / big models.
        required_limits: adapter.limits(),
        ..Default::default()
    }))
    .map_err(|e| Error::RequestDevice {
        adapter: info.name.clone(),
        message: e.to_string(),
    })?;
    Ok((device, queue, info))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn storage_is_whole_vec4s() {
        assert_eq!(storage_len(0), 4);
        assert_eq!(storage_len(1), 4);
        assert_eq!(storage_len(4), 4);
        assert_eq!(storage_len(5), 8);
        assert_eq!(storage_len(129), 132);
    }

    fn info(name: &str, t: wgpu::DeviceType) -> wgpu::AdapterInfo {
        wgpu::AdapterInfo {
            name: name.into(),
            ..wgpu::AdapterInfo::new(t, wgpu::Backend::Vulkan)
        }
    }

    #[test]
    fn selection_policy() {
        use wgpu::DeviceType::*;
        let lava = info("llvmpipe (LLVM 15.0.6, 256 bits)", Cpu);
        let igpu = info("Intel UHD", IntegratedGpu);
        let dgpu = info("NVIDIA H100", DiscreteGpu);
        // software only: refused unless allowed
        let e = select_adapter(std::slice::from_ref(&lava), AdapterPolicy::HardwareOnly, None).unwrap_err();
        assert!(matches!(e, Error::NoAdapter(_)), "{e}");
        let (i, why) = select_adapter(std::slice::from_ref(&lava), AdapterPolicy::AllowSoftware, None).unwrap();
        assert_eq!(i, 0);
        assert!(why.contains("software"), "{why}");
        // hardware preferred even when software is allowed; discrete over integrated
        let all = [lava.clone(), igpu.clone(), dgpu.clone()];
        assert_eq!(select_adapter(&all, AdapterPolicy::AllowSoftware, None).unwrap().0, 2);
        assert_eq!(select_adapter(&all, AdapterPolicy::HardwareOnly, None).unwrap().0, 2);
        // name filter, case-insensitive
        assert_eq!(
            select_adapter(&all, AdapterPolicy::HardwareOnly, Some("intel"))
                .unwrap()
                .0,
            1
        );
        assert!(select_adapter(&all, AdapterPolicy::HardwareOnly, Some("amd")).is_err());
        assert!(select_adapter(&all, AdapterPolicy::HardwareOnly, Some("llvm")).is_err());
        assert_eq!(
            select_adapter(&all, AdapterPolicy::AllowSoftware, Some("LLVM"))
                .unwrap()
                .0,
            0
        );
        assert!(matches!(
            select_adapter(&[], AdapterPolicy::AllowSoftware, None),
            Err(Error::NoAdapter(_))
        ));
        assert!(is_software(&info("SwiftShader Device", Other)));
    }
}
