//! wgpu on the Vulkan instance and device that the OpenXR runtime creates
//! (`XR_KHR_vulkan_enable2`), and swapchain images wrapped as wgpu textures.
//!
//! This is the only place that touches raw Vulkan handles. It must not know
//! about quads, gaze or the robot.

use std::ffi::c_char;

use ash::vk::{self, Handle as _};
use openxr as xr;
use wgpu::hal;
use wgpu::hal::api::Vulkan as HalVulkan;

use super::XrError;

/// The Vulkan version we ask for; wgpu needs at least 1.1.
const WANTED_VK_VERSION: (u32, u32) = (1, 2);

/// wgpu built on the runtime's Vulkan objects, plus the raw handles the
/// OpenXR session needs.
pub struct XrGpu {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub adapter: wgpu::Adapter,
    pub instance: wgpu::Instance,
    pub session_info: xr::vulkan::SessionCreateInfo,
    pub adapter_name: String,
    /// Keeps the Vulkan loader library loaded as long as any handle lives.
    _vk_entry: ash::Entry,
}

fn vk_err(call: &'static str, result: vk::Result) -> XrError {
    XrError::Vulkan { call, result }
}

/// Pick the Vulkan API version: ours, limited to what the runtime accepts.
fn vk_api_version(reqs: &xr::vulkan::Requirements) -> Result<u32, XrError> {
    let min = reqs.min_api_version_supported;
    let max = reqs.max_api_version_supported;
    let wanted = xr::Version::new(WANTED_VK_VERSION.0 as u16, WANTED_VK_VERSION.1 as u16, 0);
    let chosen = if wanted.major() > max.major()
        || (wanted.major() == max.major() && wanted.minor() > max.minor())
    {
        max
    } else {
        wanted
    };
    if chosen.major() < min.major()
        || (chosen.major() == min.major() && chosen.minor() < min.minor())
        || (chosen.major(), chosen.minor()) < (1, 1)
    {
        return Err(XrError::Unsupported(format!(
            "the runtime wants Vulkan {}.{}..{}.{}, wgpu needs at least 1.1",
            min.major(),
            min.minor(),
            max.major(),
            max.minor()
        )));
    }
    Ok(vk::make_api_version(
        0,
        u32::from(chosen.major()),
        u32::from(chosen.minor()),
        0,
    ))
}

impl XrGpu {
    /// Create the Vulkan instance and device through the runtime and build
    /// wgpu on them.
    pub fn new(instance: &xr::Instance, system: xr::SystemId) -> Result<Self, XrError> {
        let reqs = instance.graphics_requirements::<xr::Vulkan>(system)?;
        let api_version = vk_api_version(&reqs)?;
        let vk_instance = create_instance(instance, system, api_version)?;
        let phd = vk::PhysicalDevice::from_raw(vk_instance.physical_device as u64);
        let exposed = vk_instance.hal.expose_adapter(phd).ok_or_else(|| {
            XrError::gpu_msg("wgpu cannot use the runtime's Vulkan physical device")
        })?;
        let adapter_name = exposed.info.name.clone();
        let vk_device = create_device(instance, system, &vk_instance, &exposed)?;
        let session_info = xr::vulkan::SessionCreateInfo {
            instance: vk_instance.raw,
            physical_device: vk_instance.physical_device,
            device: vk_device.raw,
            queue_family_index: vk_device.queue_family_index,
            queue_index: 0,
        };
        let vk_entry = vk_instance.entry.clone();
        let (wgpu_instance, adapter, device, queue) =
            build_wgpu(vk_instance.hal, exposed, vk_device)?;
        Ok(Self {
            device,
            queue,
            adapter,
            instance: wgpu_instance,
            session_info,
            adapter_name,
            _vk_entry: vk_entry,
        })
    }

    /// The same device as the project's [`gazexr_render::gpu::Gpu`] (shared handles).
    pub fn as_gpu(&self) -> gazexr_render::gpu::Gpu {
        gazexr_render::gpu::Gpu {
            instance: self.instance.clone(),
            adapter: self.adapter.clone(),
            device: self.device.clone(),
            queue: self.queue.clone(),
            info: self.adapter.get_info(),
        }
    }

    /// Wrap one runtime-owned swapchain image as a wgpu texture. The runtime
    /// keeps owning the image and its memory.
    ///
    /// # Safety
    /// `image` must be a `VkImage` of this device, created with `desc`'s size,
    /// format and usages, and must outlive the returned texture.
    pub(crate) unsafe fn wrap_swapchain_image(
        &self,
        image: u64,
        desc: &wgpu::TextureDescriptor<'_>,
    ) -> Result<wgpu::Texture, XrError> {
        let hal_desc = hal::TextureDescriptor {
            label: desc.label,
            size: desc.size,
            mip_level_count: desc.mip_level_count,
            sample_count: desc.sample_count,
            dimension: desc.dimension,
            format: desc.format,
            usage: texture_uses(desc.usage),
            memory_flags: hal::MemoryFlags::empty(),
            view_formats: Vec::new(),
        };
        // SAFETY: wgpu is built on the Vulkan backend here, so as_hal finds it.
        let hal_device = unsafe { self.device.as_hal::<HalVulkan>() }
            .ok_or_else(|| XrError::gpu_msg("the wgpu device is not a Vulkan device"))?;
        // SAFETY: per this function's contract; a no-op drop callback leaves the image to
        // the runtime, and External memory leaves its memory to the runtime.
        let hal_texture = unsafe {
            hal_device.texture_from_raw(
                vk::Image::from_raw(image),
                &hal_desc,
                Some(Box::new(|| {})),
                hal::vulkan::TextureMemory::External,
            )
        };
        drop(hal_device);
        // SAFETY: created from this device with `desc`. UNINITIALIZED: wgpu moves the
        // image out of whatever layout it is in, discarding it (we overwrite all of it).
        Ok(unsafe {
            self.device.create_texture_from_hal::<HalVulkan>(
                hal_texture,
                desc,
                wgpu::TextureUses::UNINITIALIZED,
            )
        })
    }
}

/// The Vulkan instance the runtime created for us, and wgpu-hal's hold on it.
struct RuntimeInstance {
    entry: ash::Entry,
    ash: ash::Instance,
    raw: xr::sys::platform::VkInstance,
    /// The physical device the runtime wants us to render on.
    physical_device: xr::sys::platform::VkPhysicalDevice,
    hal: hal::vulkan::Instance,
}

/// The Vulkan device the runtime created for us, opened by wgpu-hal.
struct RuntimeDevice {
    raw: xr::sys::platform::VkDevice,
    queue_family_index: u32,
    open: hal::OpenDevice<HalVulkan>,
    features: wgpu::Features,
    limits: wgpu::Limits,
}

/// Step 1: load Vulkan, have the runtime create the instance, and hand it
/// to wgpu-hal.
fn create_instance(
    instance: &xr::Instance,
    system: xr::SystemId,
    api_version: u32,
) -> Result<RuntimeInstance, XrError> {
    // SAFETY: loads the system's Vulkan loader; its entry points follow the Vulkan spec.
    let vk_entry = unsafe { ash::Entry::load() }
        .map_err(|e| XrError::gpu("cannot load the Vulkan loader", e))?;

    let flags = wgpu::InstanceFlags::empty();
    let instance_exts = hal::vulkan::Instance::desired_extensions(&vk_entry, api_version, flags)
        .map_err(|e| XrError::gpu("Vulkan instance extensions", e))?;
    let raw_instance =
        create_vk_instance(instance, system, &vk_entry, api_version, &instance_exts)?;
    let vk_instance_handle = vk::Instance::from_raw(raw_instance as u64);
    // SAFETY: the handle was just created from this entry.
    let ash_instance = unsafe { ash::Instance::load(vk_entry.static_fn(), vk_instance_handle) };

    // SAFETY: the instance came from xrCreateVulkanInstanceKHR for this system.
    let raw_phd = unsafe { instance.vulkan_graphics_device(system, raw_instance) }?;

    // wgpu-hal takes ownership of the instance (destroys it when the last user drops).
    // SAFETY: created from `vk_entry` with `api_version` and `instance_exts` (a superset
    // of desired_extensions: it is exactly that list).
    let hal_instance = unsafe {
        hal::vulkan::Instance::from_raw(
            vk_entry.clone(),
            ash_instance.clone(),
            api_version,
            0,
            None,
            instance_exts,
            flags,
            wgpu::MemoryBudgetThresholds::default(),
            false,
            None,
        )
    }
    .map_err(|e| XrError::gpu("wgpu-hal instance", e))?;
    Ok(RuntimeInstance {
        entry: vk_entry,
        ash: ash_instance,
        raw: raw_instance,
        physical_device: raw_phd,
        hal: hal_instance,
    })
}

/// `xrCreateVulkanInstanceKHR` with our application info and `extensions`.
fn create_vk_instance(
    instance: &xr::Instance,
    system: xr::SystemId,
    vk_entry: &ash::Entry,
    api_version: u32,
    extensions: &[&std::ffi::CStr],
) -> Result<xr::sys::platform::VkInstance, XrError> {
    let instance_ext_ptrs: Vec<*const c_char> = extensions.iter().map(|e| e.as_ptr()).collect();
    let app_name = c"gazexr";
    let app_info = vk::ApplicationInfo::default()
        .application_name(app_name)
        .application_version(1)
        .engine_name(app_name)
        .engine_version(1)
        .api_version(api_version);
    let create_info = vk::InstanceCreateInfo::default()
        .application_info(&app_info)
        .enabled_extension_names(&instance_ext_ptrs);

    let get_instance_proc_addr = vk_entry.static_fn().get_instance_proc_addr;
    // SAFETY: `create_info` and everything it points to outlive the call; the
    // function pointer is the loader's vkGetInstanceProcAddr (same ABI as OpenXR's type).
    let raw_instance = unsafe {
        instance.create_vulkan_instance(
            system,
            std::mem::transmute::<
                vk::PFN_vkGetInstanceProcAddr,
                xr::sys::platform::VkGetInstanceProcAddr,
            >(get_instance_proc_addr),
            &create_info as *const vk::InstanceCreateInfo<'_> as *const _,
        )
    }?
    .map_err(|r| {
        vk_err(
            "xrCreateVulkanInstanceKHR: vkCreateInstance failed",
            vk::Result::from_raw(r),
        )
    })?;
    Ok(raw_instance)
}

/// Step 2: have the runtime create the device (one graphics queue, the
/// extensions and features wgpu needs) and open it in wgpu-hal.
fn create_device(
    instance: &xr::Instance,
    system: xr::SystemId,
    vk_instance: &RuntimeInstance,
    exposed: &hal::ExposedAdapter<HalVulkan>,
) -> Result<RuntimeDevice, XrError> {
    let ash_instance = &vk_instance.ash;
    let phd = vk::PhysicalDevice::from_raw(vk_instance.physical_device as u64);
    // SAFETY: `phd` belongs to `ash_instance`.
    let families = unsafe { ash_instance.get_physical_device_queue_family_properties(phd) };
    let family_index = families
        .iter()
        .position(|f| f.queue_flags.contains(vk::QueueFlags::GRAPHICS))
        .ok_or_else(|| XrError::gpu_msg("the Vulkan device has no graphics queue"))?
        as u32;

    let features = wgpu::Features::empty();
    let device_exts = exposed.adapter.required_device_extensions(features);
    let device_ext_ptrs: Vec<*const c_char> = device_exts.iter().map(|e| e.as_ptr()).collect();
    let mut phd_features = exposed
        .adapter
        .physical_device_features(&device_exts, features);
    let priorities = [1.0f32];
    let queue_infos = [vk::DeviceQueueCreateInfo::default()
        .queue_family_index(family_index)
        .queue_priorities(&priorities)];
    let device_create = vk::DeviceCreateInfo::default()
        .queue_create_infos(&queue_infos)
        .enabled_extension_names(&device_ext_ptrs);
    let device_create = phd_features.add_to_device_create(device_create);
    let raw_device = create_vk_device(instance, system, vk_instance, &device_create)?;

    let vk_device_handle = vk::Device::from_raw(raw_device as u64);
    // SAFETY: the device was just created on this instance.
    let ash_device = unsafe { ash::Device::load(ash_instance.fp_v1_0(), vk_device_handle) };

    let limits = exposed.capabilities.limits.clone();
    // SAFETY: created from this adapter with `family_index`, `device_exts` and the
    // features from physical_device_features(); wgpu-hal takes ownership of it.
    let open_device = unsafe {
        exposed.adapter.device_from_raw(
            ash_device,
            None,
            &device_exts,
            features,
            &limits,
            &wgpu::MemoryHints::MemoryUsage,
            family_index,
            0,
        )
    }
    .map_err(|e| XrError::gpu("wgpu-hal device", e))?;
    Ok(RuntimeDevice {
        raw: raw_device,
        queue_family_index: family_index,
        open: open_device,
        features,
        limits,
    })
}

/// `xrCreateVulkanDeviceKHR` on the runtime's physical device.
fn create_vk_device(
    instance: &xr::Instance,
    system: xr::SystemId,
    vk_instance: &RuntimeInstance,
    device_create: &vk::DeviceCreateInfo<'_>,
) -> Result<xr::sys::platform::VkDevice, XrError> {
    let get_instance_proc_addr = vk_instance.entry.static_fn().get_instance_proc_addr;
    // SAFETY: as above; `device_create` and its chain live through the call.
    let raw_device = unsafe {
        instance.create_vulkan_device(
            system,
            std::mem::transmute::<
                vk::PFN_vkGetInstanceProcAddr,
                xr::sys::platform::VkGetInstanceProcAddr,
            >(get_instance_proc_addr),
            vk_instance.physical_device,
            device_create as *const vk::DeviceCreateInfo<'_> as *const _,
        )
    }?
    .map_err(|r| {
        vk_err(
            "xrCreateVulkanDeviceKHR: vkCreateDevice failed",
            vk::Result::from_raw(r),
        )
    })?;
    Ok(raw_device)
}

/// Step 3: wgpu's instance, adapter, device and queue on the hal objects.
fn build_wgpu(
    hal_instance: hal::vulkan::Instance,
    exposed: hal::ExposedAdapter<HalVulkan>,
    vk_device: RuntimeDevice,
) -> Result<(wgpu::Instance, wgpu::Adapter, wgpu::Device, wgpu::Queue), XrError> {
    // SAFETY: the adapter and device were created from this hal instance.
    let wgpu_instance = unsafe { wgpu::Instance::from_hal::<HalVulkan>(hal_instance) };
    // SAFETY: `exposed` came from the same hal instance that `wgpu_instance` wraps.
    let adapter = unsafe { wgpu_instance.create_adapter_from_hal(exposed) };
    // SAFETY: the open device belongs to that adapter, and the descriptor asks for no
    // more features or limits than it was opened with.
    let (device, queue) = unsafe {
        adapter.create_device_from_hal(
            vk_device.open,
            &wgpu::DeviceDescriptor {
                label: Some("gazexr-xr"),
                required_features: vk_device.features,
                required_limits: vk_device.limits,
                memory_hints: wgpu::MemoryHints::MemoryUsage,
                ..Default::default()
            },
        )
    }
    .map_err(|e| XrError::gpu("wgpu device", e))?;
    Ok((wgpu_instance, adapter, device, queue))
}

fn texture_uses(usage: wgpu::TextureUsages) -> wgpu::TextureUses {
    let mut uses = wgpu::TextureUses::empty();
    if usage.contains(wgpu::TextureUsages::COPY_SRC) {
        uses |= wgpu::TextureUses::COPY_SRC;
    }
    if usage.contains(wgpu::TextureUsages::COPY_DST) {
        uses |= wgpu::TextureUses::COPY_DST;
    }
    if usage.contains(wgpu::TextureUsages::TEXTURE_BINDING) {
        uses |= wgpu::TextureUses::RESOURCE;
    }
    if usage.contains(wgpu::TextureUsages::RENDER_ATTACHMENT) {
        uses |= wgpu::TextureUses::COLOR_TARGET;
    }
    uses
}

/// Vulkan format codes used for swapchains, paired with their wgpu format, best first.
pub(crate) const SWAPCHAIN_FORMATS: [(i64, wgpu::TextureFormat); 4] = [
    (
        vk::Format::R8G8B8A8_SRGB.as_raw() as i64,
        wgpu::TextureFormat::Rgba8UnormSrgb,
    ),
    (
        vk::Format::B8G8R8A8_SRGB.as_raw() as i64,
        wgpu::TextureFormat::Bgra8UnormSrgb,
    ),
    (
        vk::Format::R8G8B8A8_UNORM.as_raw() as i64,
        wgpu::TextureFormat::Rgba8Unorm,
    ),
    (
        vk::Format::B8G8R8A8_UNORM.as_raw() as i64,
        wgpu::TextureFormat::Bgra8Unorm,
    ),
];
