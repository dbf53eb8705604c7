//! The kernel cache: shader modules (from the registry in [`super::shaders`]) and compute
//! pipelines, compiled on first use and keyed by shader, entry point and override constants.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use super::error::{GpuError, GpuResult};
use super::shaders::shader_source;

/// One compute entry point with its override constants (pipeline-creation-time specialisation,
/// e.g. workgroup size or tile shape).
#[derive(Clone, Debug, PartialEq)]
pub struct Kernel {
    /// Shader file stem in `shaders/` (e.g. `"matmul"`).
    pub shader: &'static str,
    /// Entry point name.
    pub entry: &'static str,
    /// WGSL `override` constants, by name.
    pub constants: Vec<(&'static str, f64)>,
}

impl Kernel {
    /// A kernel without override constants.
    pub fn new(shader: &'static str, entry: &'static str) -> Self {
        Self { shader, entry, constants: Vec::new() }
    }
    /// Adds an override constant.
    pub fn with(mut self, name: &'static str, value: f64) -> Self {
        self.constants.push((name, value));
        self
    }
    /// Cache key and label: `shader::entry[k=v,...]`.
    pub fn label(&self) -> String {
        let mut s = format!("{}::{}", self.shader, self.entry);
        if !self.constants.is_empty() {
            let c: Vec<String> = self.constants.iter().map(|(k, v)| format!("{k}={v}")).collect();
            s.push_str(&format!("[{}]", c.join(",")));
        }
        s
    }
}

/// Compiled shader modules and pipelines, created on first use.
#[derive(Default)]
pub struct KernelCache {
    modules: Mutex<HashMap<&'static str, Arc<wgpu::ShaderModule>>>,
    pipelines: Mutex<HashMap<String, Arc<wgpu::ComputePipeline>>>,
}

impl KernelCache {
    fn module(&self, device: &wgpu::Device, shader: &'static str, entry: &str) -> GpuResult<Arc<wgpu::ShaderModule>> {
        let mut m = self.modules.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(module) = m.get(shader) {
            return Ok(module.clone());
        }
        let src = shader_source(shader).ok_or_else(|| GpuError::UnknownShader(shader.to_string()))?;
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor { label: Some(shader), source: wgpu::ShaderSource::Wgsl(src.into()) });
        if let Some(err) = pollster::block_on(scope.pop()) {
            return Err(GpuError::ShaderCompile { shader: shader.to_string(), entry: entry.to_string(), message: err.to_string() });
        }
        let module = Arc::new(module);
        m.insert(shader, module.clone());
        Ok(module)
    }

    /// The pipeline for `kernel`, compiled on first use.
    pub fn get(&self, device: &wgpu::Device, kernel: &Kernel) -> GpuResult<Arc<wgpu::ComputePipeline>> {
        let key = kernel.label();
        if let Some(p) = self.pipelines.lock().unwrap_or_else(|p| p.into_inner()).get(&key) {
            return Ok(p.clone());
        }
        let module = self.module(device, kernel.shader, kernel.entry)?;
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(&key),
            layout: None,
            module: &module,
            entry_point: Some(kernel.entry),
            compilation_options: wgpu::PipelineCompilationOptions { constants: &kernel.constants, zero_initialize_workgroup_memory: false },
            cache: None,
        });
        if let Some(err) = pollster::block_on(scope.pop()) {
            return Err(GpuError::ShaderCompile { shader: kernel.shader.to_string(), entry: kernel.entry.to_string(), message: err.to_string() });
        }
        let pipeline = Arc::new(pipeline);
        self.pipelines.lock().unwrap_or_else(|p| p.into_inner()).insert(key, pipeline.clone());
        Ok(pipeline)
    }
}
