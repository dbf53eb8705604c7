//! Headless wgpu instance, adapter choice, device and the dispatch/readback helpers.

use std::sync::Arc;

use super::error::{GpuError, GpuResult};
use super::kernel::{Kernel, KernelCache};
use super::memory::{AllocCounter, TrackedBuffer};

/// Environment variable that forces an adapter by (case-insensitive) substring of its name,
/// e.g. `SCCLOC_ADAPTER=llvmpipe` or `SCCLOC_ADAPTER=nvidia`.
pub const ADAPTER_ENV: &str = "SCCLOC_ADAPTER";

/// Which family of kernel variants suits the adapter (docs/architecture.md §3): on CPU adapters
/// (lavapipe) workgroup-shared tiling is slow and register blocking with subgroup broadcast
/// wins; GPUs want the opposite.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KernelVariant {
    /// Workgroup-memory tiled kernels (discrete/integrated GPUs).
    Gpu,
    /// Register-blocked kernels without shared memory (CPU adapters such as lavapipe).
    Cpu,
}

/// How to choose the adapter.
#[derive(Clone, Debug, Default)]
pub struct GpuOptions {
    /// Substring of the adapter name to require; `None` reads [`ADAPTER_ENV`], and without it the
    /// best adapter is taken (discrete > integrated > virtual > CPU).
    pub adapter_name: Option<String>,
    /// Force a kernel variant instead of deriving it from the device type.
    pub variant: Option<KernelVariant>,
}

/// Description of the chosen adapter, for `sccloc info` and reports.
#[derive(Clone, Debug, serde::Serialize)]
pub struct AdapterSummary {
    /// Adapter name as the driver reports it.
    pub name: String,
    /// Backend (Vulkan, Metal, Dx12).
    pub backend: String,
    /// Device type (DiscreteGpu, Cpu, ...).
    pub device_type: String,
    /// Driver name and version.
    pub driver: String,
    /// Largest storage-buffer binding, bytes.
    pub max_storage_binding: u64,
    /// Largest buffer, bytes.
    pub max_buffer: u64,
    /// Workgroup shared memory, bytes.
    pub max_workgroup_storage: u32,
    /// Invocations per workgroup.
    pub max_invocations: u32,
    /// Subgroup size range reported by the adapter.
    pub subgroup_size: (u32, u32),
    /// Whether SUBGROUP was enabled on the device.
    pub subgroups: bool,
    /// Whether SHADER_F16 was enabled on the device.
    pub shader_f16: bool,
    /// Kernel variant in use.
    pub variant: String,
}

/// One GPU device with its queue, kernel cache and allocation counter.
/// Create once and pass by reference; it is `Send + Sync`.
pub struct GpuContext {
    pub(crate) device: wgpu::Device,
    pub(crate) queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    limits: wgpu::Limits,
    features: wgpu::Features,
    variant: KernelVariant,
    alloc: Arc<AllocCounter>,
    kernels: KernelCache,
    submissions: std::sync::atomic::AtomicU64,
    readbacks: std::sync::atomic::AtomicU64,
    /// Per-kernel wall time while profiling ([`GpuContext::profile_kernels`]).
    profile: std::sync::Mutex<Option<std::collections::BTreeMap<String, KernelTime>>>,
}

/// Device time of one kernel (shader, entry point and constants) while the context profiles
/// ([`GpuContext::profile_kernels`]): every dispatch of it submitted alone and waited for, so
/// `seconds` is wall time including the submission, as a query sees it on a CPU adapter.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct KernelTime {
    /// Dispatches recorded.
    pub dispatches: u64,
    /// Wall seconds from submit to completion, summed over the dispatches.
    pub seconds: f64,
}

/// How much the host has waited on the device: command submissions and GPU → CPU readbacks since
/// the context was opened. On lavapipe every readback is a full queue sync, so these two counts
/// say much of a pipeline's overhead.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct GpuCounts {
    /// Command buffers submitted.
    pub submissions: u64,
    /// Buffers read back to the host (each waits for the queue).
    pub readbacks: u64,
}

fn describe(info: &wgpu::AdapterInfo) -> String {
    format!("{} ({:?}, {:?})", info.name, info.backend, info.device_type)
}

fn rank(t: wgpu::DeviceType) -> u32 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 4,
        wgpu::DeviceType::IntegratedGpu => 3,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 1,
        wgpu::DeviceType::Other => 0,
    }
}

impl GpuContext {
    /// Opens the adapter chosen by `opts` (see [`GpuOptions`]).
    pub fn new(opts: &GpuOptions) -> GpuResult<Self> {
        // GL is deliberately not among the backends: with the Vulkan driver missing, wgpu would
        // silently fall back to GL llvmpipe (docs/architecture.md §3).
        let backends = wgpu::Backends::from_env().unwrap_or(wgpu::Backends::VULKAN | wgpu::Backends::METAL | wgpu::Backends::DX12);
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
        desc.backends = backends;
        let instance = wgpu::Instance::new(desc);
        let adapters = pollster::block_on(instance.enumerate_adapters(backends));
        let wanted = opts.adapter_name.clone().or_else(|| std::env::var(ADAPTER_ENV).ok().filter(|s| !s.is_empty()));
        let seen: Vec<String> = adapters.iter().map(|a| describe(&a.get_info())).collect();
        let chosen = adapters
            .into_iter()
            .filter(|a| match &wanted {
                Some(w) => a.get_info().name.to_lowercase().contains(&w.to_lowercase()),
                None => true,
            })
            .max_by_key(|a| rank(a.get_info().device_type));
        let adapter = chosen.ok_or(GpuError::NoAdapter { wanted, seen })?;
        let info = adapter.get_info();
        let available = adapter.features();
        let wanted_features = wgpu::Features::SUBGROUP | wgpu::Features::SHADER_F16;
        let features = available & wanted_features;
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("scc-loc"),
            required_features: features,
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| GpuError::RequestDevice { adapter: info.name.clone(), message: e.to_string() })?;
        let variant = opts.variant.unwrap_or(if info.device_type == wgpu::DeviceType::Cpu { KernelVariant::Cpu } else { KernelVariant::Gpu });
        Ok(Self {
            device,
            queue,
            info,
            limits,
            features,
            variant,
            alloc: Arc::new(AllocCounter::default()),
            kernels: KernelCache::default(),
            submissions: Default::default(),
            readbacks: Default::default(),
            profile: Default::default(),
        })
    }

    /// The wgpu device.
    pub fn device(&self) -> &wgpu::Device {
        &self.device
    }
    /// The wgpu queue.
    pub fn queue(&self) -> &wgpu::Queue {
        &self.queue
    }
    /// Limits the device was opened with (the adapter's own).
    pub fn limits(&self) -> &wgpu::Limits {
        &self.limits
    }
    /// Features enabled on the device.
    pub fn features(&self) -> wgpu::Features {
        self.features
    }
    /// Whether subgroup operations may be used in kernels.
    pub fn has_subgroups(&self) -> bool {
        self.features.contains(wgpu::Features::SUBGROUP)
    }
    /// Kernel variant family in use.
    pub fn variant(&self) -> KernelVariant {
        self.variant
    }
    /// wgpu's adapter info.
    pub fn adapter_info(&self) -> &wgpu::AdapterInfo {
        &self.info
    }
    /// Device-memory counter.
    pub fn alloc(&self) -> &AllocCounter {
        &self.alloc
    }
    /// Human-readable adapter label: `name (backend)`.
    pub fn adapter_label(&self) -> String {
        format!("{} ({:?})", self.info.name, self.info.backend)
    }

    /// A summary for reports and `sccloc info`.
    pub fn summary(&self) -> AdapterSummary {
        AdapterSummary {
            name: self.info.name.clone(),
            backend: format!("{:?}", self.info.backend),
            device_type: format!("{:?}", self.info.device_type),
            driver: format!("{} {}", self.info.driver, self.info.driver_info),
            max_storage_binding: self.limits.max_storage_buffer_binding_size,
            max_buffer: self.limits.max_buffer_size,
            max_workgroup_storage: self.limits.max_compute_workgroup_storage_size,
            max_invocations: self.limits.max_compute_invocations_per_workgroup,
            subgroup_size: (self.info.subgroup_min_size, self.info.subgroup_max_size),
            subgroups: self.has_subgroups(),
            shader_f16: self.features.contains(wgpu::Features::SHADER_F16),
            variant: format!("{:?}", self.variant),
        }
    }

    /// Allocates a counted storage buffer of `bytes` (rounded up to 4), checked against
    /// `max_buffer_size` (a buffer past `max_storage_buffer_binding_size` can only be used by
    /// kernels that bind parts of it; `Batch::dispatch` refuses it whole). `what` names the
    /// tensor in errors.
    pub fn storage_buffer(&self, what: &str, bytes: u64) -> GpuResult<TrackedBuffer> {
        let size = bytes.max(4).div_ceil(4) * 4;
        // A buffer may exceed one binding (up to max_buffer_size): kernels then bind parts of
        // it (row bands, batch chunks), and `Batch::dispatch` refuses a whole-buffer binding
        // past max_storage_buffer_binding_size with LimitExceeded.
        if size > self.limits.max_buffer_size {
            return Err(GpuError::LimitExceeded { what: what.to_string(), requested: size, limit: self.limits.max_buffer_size, limit_name: "max_buffer_size" });
        }
        let buf = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(what),
            size,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        Ok(TrackedBuffer::new(buf, self.alloc.clone()))
    }

    /// A counted uniform buffer holding `bytes` (a `#[repr(C)]` params struct).
    pub fn uniform_buffer(&self, bytes: &[u8]) -> TrackedBuffer {
        let size = (bytes.len() as u64).max(16).div_ceil(16) * 16;
        let buf = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("params"),
            size,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        self.queue.write_buffer(&buf, 0, bytes);
        TrackedBuffer::new(buf, self.alloc.clone())
    }

    /// Writes bytes into a buffer at `offset` (bytes).
    pub fn write(&self, buf: &TrackedBuffer, offset: u64, bytes: &[u8]) {
        if !bytes.is_empty() {
            self.queue.write_buffer(buf.raw(), offset, bytes);
        }
    }

    /// Reads `bytes` bytes from the start of `buf` back to the host (waits for the GPU).
    pub fn read_bytes(&self, buf: &TrackedBuffer, bytes: u64) -> GpuResult<Vec<u8>> {
        let size = bytes.div_ceil(4) * 4;
        if size == 0 {
            return Ok(Vec::new());
        }
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let staging = TrackedBuffer::new(staging, self.alloc.clone());
        let mut enc = self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("readback") });
        enc.copy_buffer_to_buffer(buf.raw(), 0, staging.raw(), 0, size);
        self.queue.submit([enc.finish()]);
        self.submissions.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        self.readbacks.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let (tx, rx) = std::sync::mpsc::channel();
        staging.raw().map_async(wgpu::MapMode::Read, .., move |r| {
            let _ = tx.send(r);
        });
        self.wait("readback")?;
        rx.recv().map_err(|e| GpuError::Readback(e.to_string()))?.map_err(|e| GpuError::Readback(e.to_string()))?;
        let data = {
            let view = staging.raw().get_mapped_range(..).map_err(|e| GpuError::Readback(e.to_string()))?;
            view[..bytes as usize].to_vec()
        };
        staging.raw().unmap();
        Ok(data)
    }

    /// Submissions and readbacks so far (see [`GpuCounts`]).
    pub fn counts(&self) -> GpuCounts {
        use std::sync::atomic::Ordering::Relaxed;
        GpuCounts { submissions: self.submissions.load(Relaxed), readbacks: self.readbacks.load(Relaxed) }
    }

    /// Starts (clearing earlier times) or stops the kernel profile. While it runs every dispatch
    /// is submitted on its own and waited for (slower: no overlap, one sync per dispatch), and
    /// its wall time is added to its kernel's [`KernelTime`]. For `sccloc bench pipeline
    /// --kernels`.
    pub fn profile_kernels(&self, on: bool) {
        *self.profile.lock().unwrap_or_else(|e| e.into_inner()) = on.then(Default::default);
    }

    /// The kernel profile so far (label → time), most time first; empty when not profiling.
    pub fn kernel_profile(&self) -> Vec<(String, KernelTime)> {
        let g = self.profile.lock().unwrap_or_else(|e| e.into_inner());
        let mut v: Vec<(String, KernelTime)> = g.as_ref().map(|m| m.iter().map(|(k, t)| (k.clone(), *t)).collect()).unwrap_or_default();
        v.sort_by(|a, b| b.1.seconds.total_cmp(&a.1.seconds));
        v
    }

    /// Records one compute pass of `kernel` into `encoder` with `record`; while profiling, the
    /// work recorded before it is submitted first, and the pass alone is submitted and timed.
    pub(crate) fn record_pass(&self, encoder: &mut wgpu::CommandEncoder, kernel: &Kernel, record: impl FnOnce(&mut wgpu::CommandEncoder)) {
        let profiling = self.profile.lock().unwrap_or_else(|e| e.into_inner()).is_some();
        if !profiling {
            record(encoder);
            return;
        }
        let fresh = || self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("profiled") });
        let before = std::mem::replace(encoder, fresh());
        self.queue.submit([before.finish()]);
        let _ = self.device.poll(wgpu::PollType::wait_indefinitely());
        record(encoder);
        let pass = std::mem::replace(encoder, fresh());
        let t0 = std::time::Instant::now();
        self.queue.submit([pass.finish()]);
        let _ = self.device.poll(wgpu::PollType::wait_indefinitely());
        let dt = t0.elapsed().as_secs_f64();
        if let Some(m) = self.profile.lock().unwrap_or_else(|e| e.into_inner()).as_mut() {
            let t = m.entry(kernel.label()).or_default();
            t.dispatches += 1;
            t.seconds += dt;
        }
    }

    /// Blocks until all submitted work is done.
    pub fn wait(&self, during: &str) -> GpuResult<()> {
        self.device.poll(wgpu::PollType::wait_indefinitely()).map(|_| ()).map_err(|e| GpuError::Device { during: during.to_string(), message: e.to_string() })
    }

    /// Looks up (or compiles) the pipeline of `kernel`.
    pub(crate) fn pipeline(&self, kernel: &Kernel) -> GpuResult<Arc<wgpu::ComputePipeline>> {
        self.kernels.get(&self.device, kernel)
    }

    /// Starts a batch of dispatches recorded into one command encoder.
    pub fn batch(&self) -> Batch<'_> {
        Batch { ctx: self, encoder: self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("batch") }), keep: Vec::new() }
    }

    /// Runs one kernel now: binding 0 is the params uniform (skipped when `params` is empty),
    /// then `buffers` at bindings 1, 2, ... in order (0, 1, ... without params).
    pub fn dispatch(&self, kernel: &Kernel, params: &[u8], buffers: &[&TrackedBuffer], groups: [u32; 3]) -> GpuResult<()> {
        let mut b = self.batch();
        b.dispatch(kernel, params, buffers, groups)?;
        b.submit();
        Ok(())
    }

    /// Checks a workgroup count against `max_compute_workgroups_per_dimension`.
    pub fn check_groups(&self, what: &str, groups: [u32; 3]) -> GpuResult<()> {
        let lim = self.limits.max_compute_workgroups_per_dimension;
        for g in groups {
            if g > lim {
                return Err(GpuError::LimitExceeded {
                    what: what.to_string(),
                    requested: g as u64,
                    limit: lim as u64,
                    limit_name: "max_compute_workgroups_per_dimension",
                });
            }
        }
        Ok(())
    }
}

/// Dispatches recorded into one command encoder, submitted together (fewer submits, and
/// wgpu inserts the barriers between dependent passes).
pub struct Batch<'a> {
    ctx: &'a GpuContext,
    encoder: wgpu::CommandEncoder,
    keep: Vec<TrackedBuffer>,
}

impl Batch<'_> {
    /// Records one dispatch; see [`GpuContext::dispatch`] for the binding convention.
    pub fn dispatch(&mut self, kernel: &Kernel, params: &[u8], buffers: &[&TrackedBuffer], groups: [u32; 3]) -> GpuResult<()> {
        self.ctx.check_groups(&kernel.label(), groups)?;
        if groups.contains(&0) {
            return Ok(());
        }
        let pipeline = self.ctx.pipeline(kernel)?;
        let layout = pipeline.get_bind_group_layout(0);
        let uniform = if params.is_empty() { None } else { Some(self.ctx.uniform_buffer(params)) };
        let mut entries = Vec::with_capacity(buffers.len() + 1);
        let mut binding = 0u32;
        if let Some(u) = &uniform {
            entries.push(wgpu::BindGroupEntry { binding, resource: u.raw().as_entire_binding() });
            binding += 1;
        }
        let max_binding = self.ctx.limits.max_storage_buffer_binding_size;
        for (i, b) in buffers.iter().enumerate() {
            if b.size() > max_binding {
                return Err(GpuError::LimitExceeded {
                    what: format!("{} buffer {i} (binding {binding})", kernel.label()),
                    requested: b.size(),
                    limit: max_binding,
                    limit_name: "max_storage_buffer_binding_size",
                });
            }
        }
        for b in buffers {
            entries.push(wgpu::BindGroupEntry { binding, resource: b.raw().as_entire_binding() });
            binding += 1;
        }
        let bind_group = self.ctx.device.create_bind_group(&wgpu::BindGroupDescriptor { label: Some(kernel.shader), layout: &layout, entries: &entries });
        self.ctx.record_pass(&mut self.encoder, kernel, |enc| {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(kernel.entry), timestamp_writes: None });
            pass.set_pipeline(&pipeline);
            pass.set_bind_group(0, &bind_group, &[]);
            pass.dispatch_workgroups(groups[0], groups[1], groups[2]);
        });
        if let Some(u) = uniform {
            self.keep.push(u);
        }
        Ok(())
    }

    /// Records a buffer-to-buffer copy of `bytes` bytes.
    pub fn copy(&mut self, src: &TrackedBuffer, src_offset: u64, dst: &TrackedBuffer, dst_offset: u64, bytes: u64) {
        if bytes > 0 {
            self.encoder.copy_buffer_to_buffer(src.raw(), src_offset, dst.raw(), dst_offset, bytes);
        }
    }

    /// Submits everything recorded. Uniform buffers live until the submission is queued.
    pub fn submit(self) {
        self.ctx.queue.submit([self.encoder.finish()]);
        self.ctx.submissions.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        drop(self.keep);
    }
}
