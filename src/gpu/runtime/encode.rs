//! Recording several dispatches into one command encoder: [`record`] (one dispatch with its
//! uniform, the binding-size check of [`GpuContext::dispatch`]), [`whole_buffer`] bindings, and
//! [`CountedTexture`], a texture counted in the device-memory counter while it lives. Used by
//! the kernels that pack operands into textures or chain passes without a submit between them
//! (matmul's subgroup path, the guided correlation).

use super::{GpuContext, GpuError, GpuResult, Kernel, Tensor, TrackedBuffer};

/// Records one dispatch; binding 0 is a fresh uniform holding `params`. A buffer binding past
/// `max_storage_buffer_binding_size` is refused with `LimitExceeded`, as
/// [`GpuContext::dispatch`] refuses it.
pub(crate) fn record(
    ctx: &GpuContext,
    encoder: &mut wgpu::CommandEncoder,
    keep: &mut Vec<TrackedBuffer>,
    kernel: &Kernel,
    params: &[u8],
    bindings: Vec<(u32, wgpu::BindingResource)>,
    groups: [u32; 3],
) -> GpuResult<()> {
    ctx.check_groups(&kernel.label(), groups)?;
    if groups.contains(&0) {
        return Ok(());
    }
    let max_binding = ctx.limits().max_storage_buffer_binding_size;
    for (binding, resource) in &bindings {
        if let wgpu::BindingResource::Buffer(b) = resource {
            let size = b.size.map_or(b.buffer.size().saturating_sub(b.offset), |s| s.get());
            if size > max_binding {
                return Err(GpuError::LimitExceeded {
                    what: format!("{} buffer at binding {binding}", kernel.label()),
                    requested: size,
                    limit: max_binding,
                    limit_name: "max_storage_buffer_binding_size",
                });
            }
        }
    }
    let pipeline = ctx.pipeline(kernel)?;
    let layout = pipeline.get_bind_group_layout(0);
    let uniform = ctx.uniform_buffer(params);
    let mut entries = vec![wgpu::BindGroupEntry { binding: 0, resource: uniform.raw().as_entire_binding() }];
    entries.extend(bindings.into_iter().map(|(binding, resource)| wgpu::BindGroupEntry { binding, resource }));
    let bind_group = ctx.device().create_bind_group(&wgpu::BindGroupDescriptor { label: Some(kernel.entry), layout: &layout, entries: &entries });
    ctx.record_pass(encoder, kernel, |enc| {
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(kernel.entry), timestamp_writes: None });
        pass.set_pipeline(&pipeline);
        pass.set_bind_group(0, &bind_group, &[]);
        pass.dispatch_workgroups(groups[0], groups[1], groups[2]);
    });
    keep.push(uniform);
    Ok(())
}

/// A texture counted in the context's device-memory counter while it lives.
pub(crate) struct CountedTexture<'a> {
    pub(crate) view: wgpu::TextureView,
    _texture: wgpu::Texture,
    bytes: u64,
    ctx: &'a GpuContext,
}

impl<'a> CountedTexture<'a> {
    pub(crate) fn rgba32f(ctx: &'a GpuContext, label: &str, width: usize, height: usize) -> Self {
        Self::rgba32f_layers(ctx, label, width, height, None)
    }

    /// An rgba32f texture of `width × height` texels, with `layers` a 2-D array (viewed as one).
    pub(crate) fn rgba32f_layers(ctx: &'a GpuContext, label: &str, width: usize, height: usize, layers: Option<usize>) -> Self {
        let texture = ctx.device().create_texture(&wgpu::TextureDescriptor {
            label: Some(label),
            size: wgpu::Extent3d { width: width as u32, height: height as u32, depth_or_array_layers: layers.unwrap_or(1) as u32 },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Rgba32Float,
            usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::STORAGE_BINDING,
            view_formats: &[],
        });
        let bytes = (width * height * layers.unwrap_or(1) * 16) as u64;
        ctx.alloc().add(bytes);
        let dimension = layers.map(|_| wgpu::TextureViewDimension::D2Array);
        let view = texture.create_view(&wgpu::TextureViewDescriptor { dimension, ..Default::default() });
        Self { view, _texture: texture, bytes, ctx }
    }
}

impl CountedTexture<'_> {
    /// The texture's view as a binding.
    pub(crate) fn binding(&self) -> wgpu::BindingResource<'_> {
        wgpu::BindingResource::TextureView(&self.view)
    }
}

/// The whole of `t`'s buffer as a binding (for [`record`]).
pub(crate) fn whole_buffer(t: &Tensor) -> wgpu::BindingResource<'_> {
    wgpu::BindingResource::Buffer(t.buffer().raw().as_entire_buffer_binding())
}

impl Drop for CountedTexture<'_> {
    fn drop(&mut self) {
        self.ctx.alloc().sub(self.bytes);
    }
}
