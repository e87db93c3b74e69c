//! Choosing a GPU adapter and opening a device on it.
//!
//! Honours `WGPU_BACKEND` (e.g. `vulkan`, `gl`), prefers a hardware
//! adapter, falls back to a software one (Mesa's lavapipe in CI) and, when
//! there is none at all, says what to install. Knows nothing of what is
//! drawn; the compositor and the simulated cameras share one [`Gpu`].

use wgpu::{Backends, DeviceType};

#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error(
        "no GPU adapter found (backends tried: {backends}). Install a Vulkan driver; \
         for a software renderer on Debian/Ubuntu: `apt-get install mesa-vulkan-drivers libvulkan1` \
         (or choose another backend with WGPU_BACKEND=vulkan|gl)"
    )]
    NoAdapter { backends: String },
    #[error("cannot open a device on adapter {adapter}")]
    Device {
        adapter: String,
        source: wgpu::RequestDeviceError,
    },
    #[error("GPU wait failed")]
    Poll(#[from] wgpu::PollError),
    #[error("GPU buffer mapping failed")]
    Map(#[from] wgpu::BufferAsyncError),
    #[error("GPU buffer view failed")]
    MapRange(#[from] wgpu::MapRangeError),
}

/// An open device and its queue, with what was chosen.
#[derive(Debug, Clone)]
pub struct Gpu {
    pub instance: wgpu::Instance,
    pub adapter: wgpu::Adapter,
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
}

impl Gpu {
    /// Opens the best adapter for headless work.
    pub fn new() -> Result<Self, GpuError> {
        pollster::block_on(Self::new_async(None))
    }

    /// Opens the best adapter for headless work (see the module doc).
    /// Without `WGPU_BACKEND` the native APIs are tried first and GL only
    /// when they offer nothing (creating a GL instance probes EGL, which
    /// is slow and noisy on a machine without a display).
    pub async fn new_async(surface: Option<&wgpu::Surface<'_>>) -> Result<Self, GpuError> {
        let tiers = match Backends::from_env() {
            Some(chosen) => vec![chosen],
            None => vec![Backends::PRIMARY, Backends::all() - Backends::PRIMARY],
        };
        let mut last = None;
        for backends in tiers {
            let mut desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
            desc.backends = backends;
            match Self::with_instance(wgpu::Instance::new(desc), backends, surface).await {
                Ok(gpu) => return Ok(gpu),
                Err(e @ GpuError::NoAdapter { .. }) => last = Some(e),
                Err(e) => return Err(e),
            }
        }
        Err(last.unwrap_or(GpuError::NoAdapter {
            backends: "none".into(),
        }))
    }

    /// Picks the best adapter of `backends` on `instance` (hardware first,
    /// then a software fallback) that can present to `surface` when given,
    /// and opens it. A window target creates its instance and surface
    /// first, then calls this.
    pub async fn with_instance(
        instance: wgpu::Instance,
        backends: Backends,
        surface: Option<&wgpu::Surface<'_>>,
    ) -> Result<Self, GpuError> {
        let mut adapters = instance.enumerate_adapters(backends).await;
        if let Some(surface) = surface {
            adapters.retain(|a| a.is_surface_supported(surface));
        }
        adapters.sort_by_key(|a| {
            let info = a.get_info();
            rank(info.device_type, info.backend)
        });
        let adapter = match adapters.into_iter().next() {
            Some(adapter) => adapter,
            None => instance
                .request_adapter(&wgpu::RequestAdapterOptions {
                    power_preference: wgpu::PowerPreference::HighPerformance,
                    force_fallback_adapter: true,
                    compatible_surface: surface,
                    apply_limit_buckets: false,
                })
                .await
                .map_err(|_| GpuError::NoAdapter {
                    backends: format!("{backends:?}"),
                })?,
        };
        let info = adapter.get_info();
        let (device, queue) = adapter
            .request_device(&wgpu::DeviceDescriptor {
                label: Some("gazexr"),
                required_features: wgpu::Features::empty(),
                required_limits: adapter.limits(),
                experimental_features: wgpu::ExperimentalFeatures::disabled(),
                memory_hints: wgpu::MemoryHints::Performance,
                trace: wgpu::Trace::Off,
            })
            .await
            .map_err(|source| GpuError::Device {
                adapter: info.name.clone(),
                source,
            })?;
        Ok(Self {
            instance,
            adapter,
            device,
            queue,
            info,
        })
    }

    /// A software rasteriser (lavapipe, llvmpipe, WARP...).
    pub fn is_software(&self) -> bool {
        self.info.device_type == DeviceType::Cpu
    }

    /// One line naming the adapter, for logs.
    pub fn describe(&self) -> String {
        format!(
            "{} ({:?}, {:?}{})",
            self.info.name,
            self.info.backend,
            self.info.device_type,
            if self.is_software() { ", software" } else { "" }
        )
    }

    /// Blocks until all submitted GPU work has finished.
    pub fn wait_idle(&self) -> Result<(), GpuError> {
        self.device.poll(wgpu::PollType::wait_indefinitely())?;
        Ok(())
    }
}

/// Lower is better: hardware first, then virtual, then software; Vulkan
/// before GL within a kind.
fn rank(device_type: DeviceType, backend: wgpu::Backend) -> (u8, u8) {
    let kind = match device_type {
        DeviceType::DiscreteGpu => 0,
        DeviceType::IntegratedGpu => 1,
        DeviceType::VirtualGpu => 2,
        DeviceType::Other => 3,
        DeviceType::Cpu => 4,
    };
    let backend = match backend {
        wgpu::Backend::Vulkan | wgpu::Backend::Metal | wgpu::Backend::Dx12 => 0,
        _ => 1,
    };
    (kind, backend)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_adapter_error_says_what_to_install() {
        let e = GpuError::NoAdapter {
            backends: "VULKAN".into(),
        };
        let text = e.to_string();
        assert!(
            text.contains("mesa-vulkan-drivers") && text.contains("libvulkan1"),
            "{text}"
        );
        assert!(text.contains("WGPU_BACKEND"), "{text}");
    }

    #[test]
    fn hardware_ranks_before_software() {
        let gpu = rank(DeviceType::IntegratedGpu, wgpu::Backend::Gl);
        let cpu = rank(DeviceType::Cpu, wgpu::Backend::Vulkan);
        let cpu_gl = rank(DeviceType::Cpu, wgpu::Backend::Gl);
        assert!(gpu < cpu && cpu < cpu_gl);
    }
}
