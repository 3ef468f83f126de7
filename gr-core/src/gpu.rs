//! The wgpu executor (cargo feature `gpu`): runs a kernel's generated WGSL shaders
//! ([`KernelInfo::wgsl_f64`](crate::KernelInfo::wgsl_f64) / `wgsl_f32`) on a GPU, forward and
//! adjoint, with the results of the CPU executor ([`cpu`](crate::cpu)): `f64` to a few ulps,
//! `f32` to its precision. Users normally go through [`Device`](crate::Device).
//!
//! **Set-up.** [`GpuContext::new`] enumerates the adapters of the backends in
//! `WGPU_BACKEND` (default: every backend built in; this build has Vulkan), keeps those whose
//! name contains `WGPU_ADAPTER_NAME` if that is set, and takes the best one: a discrete GPU
//! before an integrated, virtual or CPU one, with `SHADER_F64` before without. It requests
//! `SHADER_F64` when the adapter has it, the default limits otherwise, except the storage
//! binding and buffer sizes, which are raised to the adapter's. [`GpuContext::global`] is the
//! one context of the process that [`Device::Gpu`](crate::Device::Gpu) uses; compute
//! pipelines are compiled once per kernel and precision and cached in the context.
//!
//! **Buffers.** The shaders' binding layout is documented in `gr-macros` (`emit_wgsl`): six
//! storage buffers at most, within wgpu's default limit of 8. A whole batch of boxes goes into
//! one buffer, holding only the kernel's inputs (in [`KernelInfo::inputs`] order) in the
//! shader's precision. When a buffer would exceed the adapter's binding size, the batch is
//! split: first into groups of boxes, dispatched one after the other, and if a single box is
//! too large, each box is cut into cubic *tiles* of `t³` interior points with their ghost
//! layers (tile `j` along an axis starts at interior point `min(j·t, N − 2g − t)`, so the
//! last tile may overlap the one before). The forward pass keeps each interior point from the
//! tile that owns it; the adjoint gives each tile the output cotangents of the points it owns
//! (zero elsewhere) and adds the gradients of the tiles into the boxes' gradient.
//!
//! **Errors** are [`GrError::Gpu`]: every device operation runs inside wgpu error scopes, so a
//! validation error or an out-of-memory condition becomes an error, never a panic.

use std::any::TypeId;
use std::collections::HashMap;
use std::fmt;
use std::ops::Range;
use std::sync::{mpsc, Arc, Mutex, OnceLock};

use ndarray::{Array5, ArrayView5};
use wgpu::util::DeviceExt;

use crate::boxes::Boxes;
use crate::device::Precision;
use crate::error::{GrError, Result};
use crate::kernel::{check_call, KernelInfo, PointKernel, WgslShaders};
use crate::stencil::Stencil;

/// Invocations per workgroup of the generated shaders.
const WORKGROUP: usize = 64;

/// Buffers are never made larger than this (2 GiB), so that every index of the shaders' `u32`
/// arithmetic stays far from overflow.
const MAX_BINDING: u64 = 1 << 31;

const INSTALL_VULKAN: &str = "install a Vulkan driver: on Debian or Ubuntu `apt-get install \
     mesa-vulkan-drivers libvulkan1` (Mesa's drivers, including lavapipe, which runs on the \
     CPU), or your GPU vendor's driver; then check `WGPU_BACKEND` (unset, or `vulkan`). Or use \
     the CPU (--device cpu)";

const REPORT_BUG: &str = "this is a bug of the gr GPU executor: please report it with the \
     adapter line; the CPU (--device cpu) computes the same";

fn gpu_error(problem: impl Into<String>, fix: impl Into<String>) -> GrError {
    GrError::Gpu {
        problem: problem.into(),
        fix: fix.into(),
    }
}

/// What the GPU executor runs on.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AdapterReport {
    /// The adapter's name, e.g. `llvmpipe (LLVM 15.0.6, 256 bits)`.
    pub name: String,
    /// The backend, e.g. `Vulkan`.
    pub backend: String,
    /// The device type: `DiscreteGpu`, `IntegratedGpu`, `VirtualGpu`, `Cpu` or `Other`.
    pub device_type: String,
    /// The driver and its version, as the adapter reports them.
    pub driver: String,
    /// Whether the device runs `f64` shaders (`SHADER_F64`).
    pub f64: bool,
}

impl AdapterReport {
    fn new(info: &wgpu::AdapterInfo, f64: bool) -> Self {
        let driver = [info.driver.as_str(), info.driver_info.as_str()]
            .iter()
            .filter(|s| !s.is_empty())
            .copied()
            .collect::<Vec<_>>()
            .join(" ");
        AdapterReport {
            name: info.name.clone(),
            backend: format!("{:?}", info.backend),
            device_type: format!("{:?}", info.device_type),
            driver,
            f64,
        }
    }
}

impl fmt::Display for AdapterReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}, backend {}, device type {}, driver {}, f64: {}",
            self.name,
            self.backend,
            self.device_type,
            if self.driver.is_empty() {
                "?"
            } else {
                &self.driver
            },
            if self.f64 { "yes" } else { "no" }
        )
    }
}

/// The three compute pipelines of one kernel in one precision.
struct Pipelines {
    forward: wgpu::ComputePipeline,
    adjoint: wgpu::ComputePipeline,
    gather: wgpu::ComputePipeline,
}

/// The bind group layouts of the three shader kinds (`emit_wgsl`'s binding layout): the
/// access of each binding, `true` = read-write.
const FORWARD_BINDINGS: [bool; 4] = [false, false, false, true];
const ADJOINT_BINDINGS: [bool; 6] = [false, false, false, false, true, true];
const GATHER_BINDINGS: [bool; 5] = [false, false, false, false, true];

/// A GPU device and queue, with the compute pipelines compiled so far.
pub struct GpuContext {
    device: wgpu::Device,
    queue: wgpu::Queue,
    report: AdapterReport,
    /// The largest storage binding (and buffer) this executor makes, in bytes.
    max_binding: u64,
    /// The largest workgroup count along one dispatch dimension.
    max_groups: u32,
    layouts: [wgpu::PipelineLayout; 3],
    bind_layouts: [wgpu::BindGroupLayout; 3],
    pipelines: Mutex<HashMap<(TypeId, Precision), Arc<Pipelines>>>,
}

impl fmt::Debug for GpuContext {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("GpuContext")
            .field("adapter", &self.report)
            .field("max_binding", &self.max_binding)
            .finish_non_exhaustive()
    }
}

/// Rank of a device type: lower is preferred.
fn type_rank(t: wgpu::DeviceType) -> u8 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    }
}

impl GpuContext {
    /// The process-wide context that [`Device::Gpu`](crate::Device::Gpu) uses, created on the
    /// first call ([`GpuContext::new`]); a failure is remembered and returned again.
    ///
    /// # Errors
    /// As [`GpuContext::new`].
    pub fn global() -> Result<&'static GpuContext> {
        static CONTEXT: OnceLock<std::result::Result<GpuContext, (String, String)>> =
            OnceLock::new();
        CONTEXT
            .get_or_init(|| {
                GpuContext::new().map_err(|e| match e {
                    GrError::Gpu { problem, fix } => (problem, fix),
                    other => (other.to_string(), REPORT_BUG.into()),
                })
            })
            .as_ref()
            .map_err(|(problem, fix)| gpu_error(problem.clone(), fix.clone()))
    }

    /// Opens the best adapter (see the [module documentation](self)) and creates a device on
    /// it.
    ///
    /// # Errors
    /// [`GrError::Gpu`] if there is no adapter (with what to install), none matches
    /// `WGPU_ADAPTER_NAME`, or the device cannot be created.
    pub fn new() -> Result<Self> {
        let backends = wgpu::Backends::from_env().unwrap_or(wgpu::Backends::all());
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
            backends,
            ..wgpu::InstanceDescriptor::new_without_display_handle_from_env()
        });
        let all = pollster::block_on(instance.enumerate_adapters(backends));
        let env_backend = std::env::var("WGPU_BACKEND").ok();
        if all.is_empty() {
            return Err(gpu_error(
                format!(
                    "no GPU adapter found (backends {backends:?}{}; this build has Vulkan only)",
                    env_backend.map_or(String::new(), |b| format!(", WGPU_BACKEND={b}"))
                ),
                INSTALL_VULKAN,
            ));
        }
        let wanted = std::env::var("WGPU_ADAPTER_NAME").ok();
        let names = || {
            all.iter()
                .map(|a| a.get_info().name)
                .collect::<Vec<_>>()
                .join("; ")
        };
        let adapter = all
            .iter()
            .filter(|a| {
                wanted
                    .as_ref()
                    .is_none_or(|w| a.get_info().name.to_lowercase().contains(&w.to_lowercase()))
            })
            .min_by_key(|a| {
                (
                    type_rank(a.get_info().device_type),
                    !a.features().contains(wgpu::Features::SHADER_F64),
                )
            })
            .ok_or_else(|| {
                gpu_error(
                    format!(
                        "no adapter's name contains WGPU_ADAPTER_NAME={} (adapters: {})",
                        wanted.clone().unwrap_or_default(),
                        names()
                    ),
                    "unset WGPU_ADAPTER_NAME or set it to a part of one of these names",
                )
            })?;
        let f64 = adapter.features().contains(wgpu::Features::SHADER_F64);
        let report = AdapterReport::new(&adapter.get_info(), f64);
        let al = adapter.limits();
        let limits = wgpu::Limits {
            max_storage_buffer_binding_size: al.max_storage_buffer_binding_size,
            max_buffer_size: al.max_buffer_size,
            ..wgpu::Limits::default()
        };
        let features = if f64 {
            wgpu::Features::SHADER_F64
        } else {
            wgpu::Features::empty()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("gr"),
            required_features: features,
            required_limits: limits.clone(),
            ..wgpu::DeviceDescriptor::default()
        }))
        .map_err(|e| {
            gpu_error(
                format!("cannot create a device on {report}: {e}"),
                "update the GPU driver, or choose another adapter with WGPU_ADAPTER_NAME, or \
                 use the CPU (--device cpu)",
            )
        })?;
        let bind_layouts = [
            &FORWARD_BINDINGS[..],
            &ADJOINT_BINDINGS[..],
            &GATHER_BINDINGS[..],
        ]
        .map(|b| bind_group_layout(&device, b));
        let layouts = bind_layouts.each_ref().map(|bl| {
            device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: None,
                bind_group_layouts: &[Some(bl)],
                immediate_size: 0,
            })
        });
        Ok(GpuContext {
            device,
            queue,
            report,
            max_binding: limits
                .max_storage_buffer_binding_size
                .min(limits.max_buffer_size)
                .min(MAX_BINDING),
            max_groups: limits.max_compute_workgroups_per_dimension,
            layouts,
            bind_layouts,
            pipelines: Mutex::new(HashMap::new()),
        })
    }

    /// The same context with storage bindings of at most `bytes` bytes (at least 4 KiB):
    /// batches are split into smaller dispatches and boxes into smaller tiles (to bound the
    /// memory of one dispatch, or to test the splitting).
    #[must_use]
    pub fn with_max_binding(mut self, bytes: u64) -> Self {
        self.max_binding = self.max_binding.min(bytes.max(4096));
        self
    }

    /// The adapter this context runs on.
    #[must_use]
    pub fn adapter(&self) -> &AdapterReport {
        &self.report
    }

    /// Checks that the device runs shaders of `precision`.
    ///
    /// # Errors
    /// [`GrError::Gpu`] for `f64` on an adapter without `SHADER_F64`, saying what to do.
    pub fn check_precision(&self, precision: Precision) -> Result<()> {
        if precision == Precision::F64 && !self.report.f64 {
            return Err(gpu_error(
                format!(
                    "the adapter {} has no 64-bit float shaders (SHADER_F64), and f64 was asked \
                     for",
                    self.report
                ),
                "ask for f32 explicitly (--precision f32, Precision::F32), or use an adapter \
                 with shaderFloat64 (most desktop GPUs; Mesa's lavapipe: `apt-get install \
                 mesa-vulkan-drivers libvulkan1` and WGPU_BACKEND=vulkan), or the CPU \
                 (--device cpu)",
            ));
        }
        Ok(())
    }

    /// Evaluates the kernel `K` on the interior of every box: [`cpu::forward`](crate::cpu::forward)
    /// on the GPU, with the same arguments, result and errors; the shaders run in `precision`.
    ///
    /// # Errors
    /// As [`cpu::forward`](crate::cpu::forward), and [`GrError::Gpu`] (see
    /// [`GpuContext::check_precision`]; a kernel without shaders of `precision`; a device
    /// failure).
    pub fn forward<K: PointKernel>(
        &self,
        boxes: &Boxes,
        dx: f64,
        params: &[f64],
        precision: Precision,
    ) -> Result<Array5<f64>> {
        let job = Job::new::<K>(self, boxes, dx, params, precision, Pass::Forward)?;
        let shape = [job.nb, job.n_out, job.ni, job.ni, job.ni];
        let mut out = Array5::zeros(shape);
        if out.is_empty() {
            return Ok(out);
        }
        let pipes = self.pipelines::<K>(precision)?;
        let data = boxes.data.as_standard_layout();
        let data = data
            .as_slice()
            .ok_or_else(|| gpu_error("box data not contiguous", REPORT_BUG))?;
        let out_s = out
            .as_slice_mut()
            .ok_or_else(|| gpu_error("forward output not contiguous", REPORT_BUG))?;
        match precision {
            Precision::F64 => job.forward::<f64>(self, &pipes, data, out_s),
            Precision::F32 => job.forward::<f32>(self, &pipes, data, out_s),
        }?;
        Ok(out)
    }

    /// Reverse mode of [`GpuContext::forward`]: [`cpu::adjoint`](crate::cpu::adjoint) on the
    /// GPU, with the same arguments, result and errors.
    ///
    /// # Errors
    /// As [`cpu::adjoint`](crate::cpu::adjoint), and as [`GpuContext::forward`].
    pub fn adjoint<K: PointKernel>(
        &self,
        boxes: &Boxes,
        dx: f64,
        params: &[f64],
        out_bar: ArrayView5<f64>,
        precision: Precision,
    ) -> Result<Array5<f64>> {
        let job = Job::new::<K>(self, boxes, dx, params, precision, Pass::Adjoint)?;
        let expected = [job.nb, job.n_out, job.ni, job.ni, job.ni];
        if out_bar.shape() != expected {
            return Err(GrError::Shape {
                what: format!(
                    "out_bar of kernel {} (box, output [{}], x, y, z over the interior: N - 2·{} \
                     points per axis, N = {})",
                    K::INFO.name,
                    K::INFO.outputs.join(", "),
                    job.g,
                    job.n
                ),
                expected: format!("{expected:?}"),
                got: format!("{:?}", out_bar.shape()),
            });
        }
        let mut grad = Array5::zeros(boxes.data.raw_dim());
        if out_bar.is_empty() {
            return Ok(grad);
        }
        let pipes = self.pipelines::<K>(precision)?;
        let data = boxes.data.as_standard_layout();
        let data = data
            .as_slice()
            .ok_or_else(|| gpu_error("box data not contiguous", REPORT_BUG))?;
        let ob = out_bar.as_standard_layout();
        let ob = ob
            .as_slice()
            .ok_or_else(|| gpu_error("out_bar not contiguous", REPORT_BUG))?;
        let gs = grad
            .as_slice_mut()
            .ok_or_else(|| gpu_error("gradient not contiguous", REPORT_BUG))?;
        match precision {
            Precision::F64 => job.adjoint::<f64>(self, &pipes, data, ob, gs),
            Precision::F32 => job.adjoint::<f32>(self, &pipes, data, ob, gs),
        }?;
        Ok(grad)
    }

    /// The pipelines of `K` in `precision`, compiled on first use.
    fn pipelines<K: PointKernel>(&self, precision: Precision) -> Result<Arc<Pipelines>> {
        self.check_precision(precision)?;
        let key = (TypeId::of::<K>(), precision);
        let mut cache = self
            .pipelines
            .lock()
            .map_err(|_| gpu_error("the pipeline cache is poisoned", REPORT_BUG))?;
        if let Some(p) = cache.get(&key) {
            return Ok(Arc::clone(p));
        }
        let info: &KernelInfo = &K::INFO;
        let shaders: WgslShaders = match precision {
            Precision::F64 => info.wgsl_f64,
            Precision::F32 => info.wgsl_f32,
        }
        .map_err(|why| {
            gpu_error(
                format!("kernel {} has no {precision} shaders: {why}", info.name),
                "use the other precision (--precision), or the CPU (--device cpu)",
            )
        })?;
        let what = format!("compiling the {precision} shaders of kernel {}", info.name);
        let p = self.checked(&what, || {
            let make = |label: &str, src: &str, layout: &wgpu::PipelineLayout| {
                let module = self
                    .device
                    .create_shader_module(wgpu::ShaderModuleDescriptor {
                        label: Some(label),
                        source: wgpu::ShaderSource::Wgsl(src.into()),
                    });
                self.device
                    .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                        label: Some(label),
                        layout: Some(layout),
                        module: &module,
                        entry_point: Some("main"),
                        compilation_options: wgpu::PipelineCompilationOptions::default(),
                        cache: None,
                    })
            };
            Ok(Pipelines {
                forward: make("forward", shaders.forward, &self.layouts[0]),
                adjoint: make("adjoint", shaders.adjoint, &self.layouts[1]),
                gather: make("gather", shaders.gather, &self.layouts[2]),
            })
        })?;
        let p = Arc::new(p);
        cache.insert(key, Arc::clone(&p));
        Ok(p)
    }

    /// Runs `f` inside validation and out-of-memory error scopes: a captured error becomes a
    /// [`GrError::Gpu`] about `what`.
    fn checked<T>(&self, what: &str, f: impl FnOnce() -> Result<T>) -> Result<T> {
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let invalid = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let r = f();
        let invalid = pollster::block_on(invalid.pop());
        let oom = pollster::block_on(oom.pop());
        if let Some(e) = oom {
            return Err(gpu_error(
                format!("{what}: out of GPU memory: {e}"),
                "run fewer boxes per call, or use f32",
            ));
        }
        if let Some(e) = invalid {
            return Err(gpu_error(format!("{what}: {e}"), REPORT_BUG));
        }
        r
    }

    /// A read-only storage buffer holding `bytes` (8 zero bytes if `bytes` is empty: a
    /// binding cannot be empty).
    fn buffer(&self, label: &str, bytes: &[u8]) -> wgpu::Buffer {
        self.device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: if bytes.is_empty() { &[0; 8] } else { bytes },
                usage: wgpu::BufferUsages::STORAGE,
            })
    }

    /// A storage buffer of `len` values of `P` (at least one) that can be cleared and copied
    /// from.
    fn empty_buffer<P: Scalar>(&self, label: &str, len: usize) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: (len.max(1) * size_of::<P>()) as u64,
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    /// Records one dispatch of `pipeline` over `points` invocations.
    fn dispatch(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        pipeline: &wgpu::ComputePipeline,
        layout: usize,
        buffers: &[&wgpu::Buffer],
        points: usize,
    ) -> Result<()> {
        let entries: Vec<wgpu::BindGroupEntry> = buffers
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: b.as_entire_binding(),
            })
            .collect();
        let bind = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &self.bind_layouts[layout],
            entries: &entries,
        });
        let groups = points.div_ceil(WORKGROUP);
        let x = groups.min(self.max_groups as usize).max(1);
        let y = groups.div_ceil(x);
        let y = u32::try_from(y)
            .ok()
            .filter(|&y| y <= self.max_groups)
            .ok_or_else(|| {
                gpu_error(format!("{points} invocations in one dispatch"), REPORT_BUG)
            })?;
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: None,
            timestamp_writes: None,
        });
        pass.set_pipeline(pipeline);
        pass.set_bind_group(0, &bind, &[]);
        pass.dispatch_workgroups(x as u32, y, 1);
        Ok(())
    }

    /// Submits `encoder` after a copy of `src` into a mapped buffer, waits, and returns the
    /// first `len` values of `src`.
    fn finish_and_read<P: Scalar>(
        &self,
        mut encoder: wgpu::CommandEncoder,
        src: &wgpu::Buffer,
        len: usize,
    ) -> Result<Vec<P>> {
        let bytes = (len.max(1) * size_of::<P>()) as u64;
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: bytes,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        encoder.copy_buffer_to_buffer(src, 0, &staging, 0, bytes);
        self.queue.submit([encoder.finish()]);
        let (tx, rx) = mpsc::channel();
        staging.map_async(wgpu::MapMode::Read, .., move |r| {
            // The receiver waits below; it cannot be gone.
            let _ = tx.send(r);
        });
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| gpu_error(format!("waiting for the GPU: {e}"), REPORT_BUG))?;
        rx.recv()
            .map_err(|e| gpu_error(format!("reading back: {e}"), REPORT_BUG))?
            .map_err(|e| gpu_error(format!("reading back: {e}"), REPORT_BUG))?;
        let view = staging
            .get_mapped_range(..)
            .map_err(|e| gpu_error(format!("reading back: {e}"), REPORT_BUG))?;
        let mut v = bytemuck::cast_slice::<u8, P>(&view).to_vec();
        v.truncate(len);
        drop(view);
        staging.unmap();
        Ok(v)
    }
}

fn bind_group_layout(device: &wgpu::Device, read_write: &[bool]) -> wgpu::BindGroupLayout {
    let entries: Vec<wgpu::BindGroupLayoutEntry> = read_write
        .iter()
        .enumerate()
        .map(|(i, &rw)| wgpu::BindGroupLayoutEntry {
            binding: i as u32,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Storage { read_only: !rw },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        })
        .collect();
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: None,
        entries: &entries,
    })
}

/// A value type of the shaders.
trait Scalar: bytemuck::Pod {
    fn from_f64(v: f64) -> Self;
    fn to_f64(self) -> f64;
}

impl Scalar for f64 {
    fn from_f64(v: f64) -> Self {
        v
    }
    fn to_f64(self) -> f64 {
        self
    }
}

impl Scalar for f32 {
    fn from_f64(v: f64) -> Self {
        v as f32
    }
    fn to_f64(self) -> f64 {
        f64::from(self)
    }
}

/// Which pass a job sizes its tiles for (the adjoint also holds the slot cotangents).
#[derive(Clone, Copy, PartialEq, Eq)]
enum Pass {
    Forward,
    Adjoint,
}

/// One kernel on one batch of boxes: the shaders' metadata and the tiling.
struct Job {
    /// Points per box edge, ghost width, interior points per edge.
    n: usize,
    g: usize,
    ni: usize,
    /// Boxes, variables per box, kernel inputs and outputs, derivative slots.
    nb: usize,
    nv: usize,
    n_in: usize,
    n_out: usize,
    n_slots: usize,
    /// Variable of each kernel input.
    input_var: Vec<usize>,
    /// `imeta` after its 5-word head: the input index of each input (the buffers hold the
    /// inputs only), the first tap of every slot and an end marker, the taps' offsets.
    imeta_tail: Vec<u32>,
    /// `fmeta`: the parameters, the slots' scales, the taps' weights.
    fmeta: Vec<f64>,
    /// Interior points per tile edge (`ni` when boxes are not cut).
    t: usize,
    /// Tiles per box edge.
    k: usize,
    /// Tiles per dispatch.
    per_dispatch: usize,
}

/// One tile: its box and its tile index along each axis.
type Tile = (usize, [usize; 3]);

impl Job {
    fn new<K: PointKernel>(
        ctx: &GpuContext,
        boxes: &Boxes,
        dx: f64,
        params: &[f64],
        precision: Precision,
        pass: Pass,
    ) -> Result<Self> {
        let info = &K::INFO;
        check_call::<K>(dx, params)?;
        let s = boxes.data.shape();
        let (nb, nv, n) = (s[0], s[1], s[2]);
        let g = info.order.ghost();
        if s[2] != s[3] || s[3] != s[4] || nv != boxes.vars.len() || n <= 2 * g {
            return Err(GrError::Shape {
                what: format!(
                    "boxes for kernel {} ({:?}-order stencils, {g} ghost points)",
                    info.name, info.order
                ),
                expected: format!("(boxes, {}, N, N, N) with N > {}", boxes.vars.len(), 2 * g),
                got: format!("{s:?}"),
            });
        }
        let input_var = info
            .inputs
            .iter()
            .map(|name| {
                boxes.var_index(name).ok_or_else(|| GrError::MissingField {
                    kernel: info.name.into(),
                    field: (*name).into(),
                    available: boxes.vars.join(", "),
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let n_in = info.inputs.len();
        let meta_err = |why: String| GrError::InvalidParameter {
            name: format!("metadata of kernel {}", info.name),
            why,
        };
        let mut stencils = Vec::with_capacity(info.d1.len() + info.d2.len());
        for d in info.d1 {
            stencils.push((d.input, Stencil::d1(info.order, d.axis, dx)));
        }
        for d in info.d2 {
            stencils.push((d.input, Stencil::d2(info.order, d.a, d.b, dx)));
        }
        let mut imeta_tail: Vec<u32> = (0..n_in as u32).collect();
        let mut fmeta: Vec<f64> = params.to_vec();
        let (mut begins, mut offsets, mut weights) = (vec![0_u32], Vec::new(), Vec::new());
        for (input, st) in stencils {
            let st = st.map_err(|e| meta_err(format!("bad derivative slot: {e}")))?;
            if input >= n_in {
                return Err(meta_err(format!(
                    "derivative slot reads input {input}, but the kernel has {n_in} inputs"
                )));
            }
            fmeta.push(st.scale());
            for &(o, w) in st.taps() {
                // Two's complement, as the shader's bitcast<i32> reads it.
                offsets.extend(o.map(|c| c as u32));
                weights.push(w);
            }
            begins.push((weights.len()) as u32);
        }
        let n_slots = begins.len() - 1;
        imeta_tail.extend(begins);
        imeta_tail.extend(offsets);
        fmeta.extend(weights);

        let ni = n - 2 * g;
        let sz = precision.bytes() as u64;
        let n_out = info.outputs.len();
        // The largest binding of one tile of `t³` interior points.
        let tile_bytes = |t: usize| -> u64 {
            let tn = (t + 2 * g) as u64;
            let t = t as u64;
            let mut m = (n_in as u64 * tn.pow(3)).max(n_out as u64 * t.pow(3));
            if pass == Pass::Adjoint {
                m = m.max(n_slots as u64 * t.pow(3));
            }
            m * sz
        };
        let limit = ctx.max_binding;
        let fits = |t: usize| tile_bytes(t) <= limit;
        let t_max = (1..=ni).rev().find(|&t| fits(t)).ok_or_else(|| {
            gpu_error(
                format!(
                    "one tile of 1 interior point of kernel {} needs {} bytes in one binding, \
                     more than the {limit} bytes the adapter allows",
                    info.name,
                    tile_bytes(1)
                ),
                "use f32 or the CPU (--device cpu)",
            )
        })?;
        // As many tiles as needed, each as small as the same count allows.
        let k = ni.div_ceil(t_max);
        let t = ni.div_ceil(k);
        let per_dispatch = usize::try_from(limit / tile_bytes(t).max(1))
            .unwrap_or(usize::MAX)
            .max(1);
        Ok(Job {
            n,
            g,
            ni,
            nb,
            nv,
            n_in,
            n_out,
            n_slots,
            input_var,
            imeta_tail,
            fmeta,
            t,
            k,
            per_dispatch,
        })
    }

    /// Points per tile edge, ghosts included.
    fn tn(&self) -> usize {
        self.t + 2 * self.g
    }

    /// Interior index of the first point of tile `j` along an axis.
    fn start(&self, j: usize) -> usize {
        (j * self.t).min(self.ni - self.t)
    }

    /// The interior points (tile coordinates) that tile `j` owns along an axis.
    fn owned(&self, j: usize) -> Range<usize> {
        j * self.t - self.start(j)..self.t
    }

    /// Every tile of every box, in groups of at most `per_dispatch`.
    fn groups(&self) -> Vec<Vec<Tile>> {
        let k = self.k;
        let tiles: Vec<Tile> = (0..self.nb)
            .flat_map(|b| (0..k * k * k).map(move |j| (b, [j / (k * k), (j / k) % k, j % k])))
            .collect();
        tiles
            .chunks(self.per_dispatch)
            .map(<[Tile]>::to_vec)
            .collect()
    }

    /// `imeta` of a dispatch over `tiles` tiles.
    fn imeta(&self, tiles: usize) -> Vec<u32> {
        let head = [self.tn(), tiles, self.n_in, self.g, self.t].map(|v| v as u32);
        head.iter().chain(&self.imeta_tail).copied().collect()
    }

    /// The metadata buffers of a dispatch over `tiles` tiles.
    fn meta_buffers<P: Scalar>(
        &self,
        ctx: &GpuContext,
        tiles: usize,
    ) -> (wgpu::Buffer, wgpu::Buffer) {
        let imeta = ctx.buffer("imeta", bytemuck::cast_slice(&self.imeta(tiles)));
        let f: Vec<P> = self.fmeta.iter().map(|&v| P::from_f64(v)).collect();
        let fmeta = ctx.buffer("fmeta", bytemuck::cast_slice(&f));
        (imeta, fmeta)
    }

    /// The kernel inputs of `tiles` in precision `P`, axes (tile, input, x, y, z).
    fn tile_inputs<P: Scalar>(&self, data: &[f64], tiles: &[Tile]) -> Vec<P> {
        let (n, tn) = (self.n, self.tn());
        let mut v = Vec::with_capacity(tiles.len() * self.n_in * tn.pow(3));
        for &(b, j) in tiles {
            let s = j.map(|j| self.start(j));
            for &var in &self.input_var {
                for x in 0..tn {
                    for y in 0..tn {
                        let row = (((b * self.nv + var) * n + s[0] + x) * n + s[1] + y) * n + s[2];
                        v.extend(data[row..row + tn].iter().map(|&d| P::from_f64(d)));
                    }
                }
            }
        }
        v
    }

    /// Calls `f(tile index in the group, tile, tile x, tile y, owned z range in the tile, box
    /// x, box y, box z of the first owned z)` for every owned interior row of every tile.
    fn owned_rows(
        &self,
        tiles: &[Tile],
        mut f: impl FnMut(usize, usize, [usize; 2], Range<usize>, [usize; 3]),
    ) {
        for (ti, &(b, j)) in tiles.iter().enumerate() {
            let s = j.map(|j| self.start(j));
            let [ox, oy, oz] = j.map(|j| self.owned(j));
            for x in ox {
                for y in oy.clone() {
                    f(
                        ti,
                        b,
                        [x, y],
                        oz.clone(),
                        [s[0] + x, s[1] + y, s[2] + oz.start],
                    );
                }
            }
        }
    }

    /// The forward pass over the box data `data` into `out`, axes (box, output, x, y, z)
    /// over the interior.
    fn forward<P: Scalar>(
        &self,
        ctx: &GpuContext,
        pipes: &Pipelines,
        data: &[f64],
        out: &mut [f64],
    ) -> Result<()> {
        let (t, ni, no) = (self.t, self.ni, self.n_out);
        for tiles in self.groups() {
            let nt = tiles.len();
            let len = nt * no * t.pow(3);
            let res = ctx.checked("running the forward shader", || {
                let input = self.tile_inputs::<P>(data, &tiles);
                let input = ctx.buffer("data", bytemuck::cast_slice(&input));
                let (imeta, fmeta) = self.meta_buffers::<P>(ctx, nt);
                let outb = ctx.empty_buffer::<P>("out", len);
                let mut enc = ctx.device.create_command_encoder(&Default::default());
                let bufs = [&input, &imeta, &fmeta, &outb];
                ctx.dispatch(&mut enc, &pipes.forward, 0, &bufs, nt * t.pow(3))?;
                ctx.finish_and_read::<P>(enc, &outb, len)
            })?;
            self.owned_rows(&tiles, |ti, b, [x, y], oz, [bx, by, bz]| {
                for o in 0..no {
                    let src = (((ti * no + o) * t + x) * t + y) * t;
                    let dst = (((b * no + o) * ni + bx) * ni + by) * ni + bz;
                    let src = &res[src + oz.start..src + oz.end];
                    for (d, s) in out[dst..dst + src.len()].iter_mut().zip(src) {
                        *d = s.to_f64();
                    }
                }
            });
        }
        Ok(())
    }

    /// The adjoint (pointwise adjoint, then the gather of the transposed stencils) with
    /// output cotangents `out_bar`, adding into `grad`, axes (box, variable, x, y, z).
    fn adjoint<P: Scalar>(
        &self,
        ctx: &GpuContext,
        pipes: &Pipelines,
        data: &[f64],
        out_bar: &[f64],
        grad: &mut [f64],
    ) -> Result<()> {
        let (t, tn, ni, no, n) = (self.t, self.tn(), self.ni, self.n_out, self.n);
        for tiles in self.groups() {
            let nt = tiles.len();
            // The cotangents of the points each tile owns; zero at the others.
            let mut ob = vec![P::from_f64(0.0); nt * no * t.pow(3)];
            self.owned_rows(&tiles, |ti, b, [x, y], oz, [bx, by, bz]| {
                for o in 0..no {
                    let dst = (((ti * no + o) * t + x) * t + y) * t;
                    let src = (((b * no + o) * ni + bx) * ni + by) * ni + bz;
                    let src = &out_bar[src..src + oz.len()];
                    for (d, s) in ob[dst + oz.start..dst + oz.end].iter_mut().zip(src) {
                        *d = P::from_f64(*s);
                    }
                }
            });
            let len = nt * self.n_in * tn.pow(3);
            let res = ctx.checked("running the adjoint shaders", || {
                let input = self.tile_inputs::<P>(data, &tiles);
                let input = ctx.buffer("data", bytemuck::cast_slice(&input));
                let (imeta, fmeta) = self.meta_buffers::<P>(ctx, nt);
                let obb = ctx.buffer("out_bar", bytemuck::cast_slice(&ob));
                let gradb = ctx.empty_buffer::<P>("grad", len);
                let slots = ctx.empty_buffer::<P>("slot_bar", self.n_slots * nt * t.pow(3));
                let mut enc = ctx.device.create_command_encoder(&Default::default());
                enc.clear_buffer(&gradb, 0, None);
                let bufs = [&input, &imeta, &fmeta, &obb, &gradb, &slots];
                ctx.dispatch(&mut enc, &pipes.adjoint, 1, &bufs, nt * t.pow(3))?;
                let bufs = [&input, &imeta, &fmeta, &slots, &gradb];
                ctx.dispatch(&mut enc, &pipes.gather, 2, &bufs, nt * tn.pow(3))?;
                ctx.finish_and_read::<P>(enc, &gradb, len)
            })?;
            for (ti, &(b, j)) in tiles.iter().enumerate() {
                let s = j.map(|j| self.start(j));
                for (k, &var) in self.input_var.iter().enumerate() {
                    for x in 0..tn {
                        for y in 0..tn {
                            let src = (((ti * self.n_in + k) * tn + x) * tn + y) * tn;
                            let dst =
                                (((b * self.nv + var) * n + s[0] + x) * n + s[1] + y) * n + s[2];
                            for (d, v) in grad[dst..dst + tn].iter_mut().zip(&res[src..src + tn]) {
                                *d += v.to_f64();
                            }
                        }
                    }
                }
            }
        }
        Ok(())
    }
}
