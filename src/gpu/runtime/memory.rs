//! The one place device memory is allocated: every buffer is counted, so peak
//! device memory (which the paper reports) can be read off at any time.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// Live and peak device bytes of one [`GpuContext`](super::GpuContext).
#[derive(Debug, Default)]
pub struct AllocCounter {
    live: AtomicU64,
    peak: AtomicU64,
    total_allocs: AtomicU64,
}

impl AllocCounter {
    /// Bytes currently allocated on the device through this context.
    pub fn live_bytes(&self) -> u64 {
        self.live.load(Ordering::Relaxed)
    }
    /// Highest value `live_bytes` has reached since creation or the last [`reset_peak`](Self::reset_peak).
    pub fn peak_bytes(&self) -> u64 {
        self.peak.load(Ordering::Relaxed)
    }
    /// Number of buffers allocated so far.
    pub fn allocations(&self) -> u64 {
        self.total_allocs.load(Ordering::Relaxed)
    }
    /// Sets the peak to the current live bytes (start of a measured region).
    pub fn reset_peak(&self) {
        self.peak.store(self.live_bytes(), Ordering::Relaxed);
    }
    /// Raises the peak to at least `bytes`: restores an enclosing measurement after a nested
    /// [`reset_peak`](Self::reset_peak) (e.g. the RoMa matcher's per-call peak inside a
    /// whole-evaluation peak).
    pub fn raise_peak(&self, bytes: u64) {
        self.peak.fetch_max(bytes, Ordering::Relaxed);
    }
    pub(crate) fn add(&self, bytes: u64) {
        let now = self.live.fetch_add(bytes, Ordering::Relaxed) + bytes;
        self.peak.fetch_max(now, Ordering::Relaxed);
        self.total_allocs.fetch_add(1, Ordering::Relaxed);
    }
    pub(crate) fn sub(&self, bytes: u64) {
        self.live.fetch_sub(bytes, Ordering::Relaxed);
    }
}

/// A wgpu buffer whose size is counted in an [`AllocCounter`] until it is dropped.
#[derive(Debug)]
pub struct TrackedBuffer {
    buffer: wgpu::Buffer,
    counter: Arc<AllocCounter>,
}

impl TrackedBuffer {
    pub(crate) fn new(buffer: wgpu::Buffer, counter: Arc<AllocCounter>) -> Self {
        counter.add(buffer.size());
        Self { buffer, counter }
    }
    /// The underlying wgpu buffer.
    pub fn raw(&self) -> &wgpu::Buffer {
        &self.buffer
    }
    /// Size in bytes.
    pub fn size(&self) -> u64 {
        self.buffer.size()
    }
}

impl Drop for TrackedBuffer {
    fn drop(&mut self) {
        self.counter.sub(self.buffer.size());
        self.buffer.destroy();
    }
}
