//! Dispatching the shaders: the compute pipelines of a kernel (compiled once per precision),
//! the bind group layouts, the storage buffers, the dispatches and the read-back, all inside
//! wgpu error scopes.

use std::any::TypeId;
use std::sync::{mpsc, Arc};

use wgpu::util::DeviceExt;

use crate::error::Result;
use crate::exec::precision::Precision;
use crate::kernel::{KernelInfo, PointKernel, WgslShaders};

use super::context::GpuContext;
use super::{gpu_error, REPORT_BUG};

/// Invocations per workgroup of the generated shaders.
const WORKGROUP: usize = 64;

/// The three compute pipelines of one kernel in one precision.
pub(super) struct Pipelines {
    pub(super) forward: wgpu::ComputePipeline,
    pub(super) adjoint: wgpu::ComputePipeline,
    pub(super) gather: wgpu::ComputePipeline,
}

/// The bind group layouts of the three shader kinds (`emit_wgsl`'s binding layout): the
/// access of each binding, `true` = read-write.
pub(super) const FORWARD_BINDINGS: [bool; 4] = [false, false, false, true];
pub(super) const ADJOINT_BINDINGS: [bool; 6] = [false, false, false, false, true, true];
pub(super) const GATHER_BINDINGS: [bool; 5] = [false, false, false, false, true];

impl GpuContext {
    /// The pipelines of `K` in `precision`, compiled on first use.
    pub(super) fn pipelines<K: PointKernel>(&self, precision: Precision) -> Result<Arc<Pipelines>> {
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
    pub(super) fn checked<T>(&self, what: &str, f: impl FnOnce() -> Result<T>) -> Result<T> {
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
    pub(super) fn buffer(&self, label: &str, bytes: &[u8]) -> wgpu::Buffer {
        self.device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: if bytes.is_empty() { &[0; 8] } else { bytes },
                usage: wgpu::BufferUsages::STORAGE,
            })
    }

    /// A storage buffer of `len` values of `P` (at least one) that can be cleared and copied
    /// from.
    pub(super) fn empty_buffer<P: Scalar>(&self, label: &str, len: usize) -> wgpu::Buffer {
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
    pub(super) fn dispatch(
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
    pub(super) fn finish_and_read<P: Scalar>(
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

pub(super) fn bind_group_layout(
    device: &wgpu::Device,
    read_write: &[bool],
) -> wgpu::BindGroupLayout {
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
pub(super) trait Scalar: bytemuck::Pod {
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
