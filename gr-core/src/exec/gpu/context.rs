//! The GPU context: the adapter chosen and what it reports, the device and queue, and the
//! entry points that run a kernel on them ([`GpuContext::forward`], [`GpuContext::adjoint`]).

use std::any::TypeId;
use std::collections::HashMap;
use std::fmt;
use std::sync::{Arc, Mutex, OnceLock};

use ndarray::{Array5, ArrayView5};

use crate::boxes::Boxes;
use crate::error::{GrError, Result};
use crate::exec::precision::Precision;
use crate::kernel::PointKernel;

use super::dispatch::{
    bind_group_layout, Pipelines, ADJOINT_BINDINGS, FORWARD_BINDINGS, GATHER_BINDINGS,
};
use super::job::{Job, Pass};
use super::{gpu_error, REPORT_BUG};

/// Buffers are never made larger than this (2 GiB), so that every index of the shaders' `u32`
/// arithmetic stays far from overflow.
const MAX_BINDING: u64 = 1 << 31;

const INSTALL_VULKAN: &str = "install a Vulkan driver: on Debian or Ubuntu `apt-get install \
     mesa-vulkan-drivers libvulkan1` (Mesa's drivers, including lavapipe, which runs on the \
     CPU), or your GPU vendor's driver; then check `WGPU_BACKEND` (unset, or `vulkan`). Or use \
     the CPU (--device cpu)";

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

/// A GPU device and queue, with the compute pipelines compiled so far.
pub struct GpuContext {
    pub(super) device: wgpu::Device,
    pub(super) queue: wgpu::Queue,
    report: AdapterReport,
    /// The largest storage binding (and buffer) this executor makes, in bytes.
    pub(super) max_binding: u64,
    /// The largest workgroup count along one dispatch dimension.
    pub(super) max_groups: u32,
    pub(super) layouts: [wgpu::PipelineLayout; 3],
    pub(super) bind_layouts: [wgpu::BindGroupLayout; 3],
    pub(super) pipelines: Mutex<HashMap<(TypeId, Precision), Arc<Pipelines>>>,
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

    /// Opens the best adapter (see the [module documentation](super)) and creates a device on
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
}
