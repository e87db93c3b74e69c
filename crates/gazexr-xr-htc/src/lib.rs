//! `XR_HTC_eye_tracker`: HTC's per-eye gaze and eye openness.
//!
//! The extension is HTC's own (VIVE OpenXR SDK); the Khronos registry, and
//! so `openxr-sys`, only reserve its number (327). These are its C types as
//! HTC's SDK declares them, written once here for both the headset and the
//! test API layer that plays such a tracker. Structure types follow the
//! registry's rule for extension 327: `1000000000 + 326·1000 + n`.

use std::ffi::c_void;

use openxr_sys as sys;

pub const EXTENSION_NAME: &str = "XR_HTC_eye_tracker";

pub const TYPE_EYE_TRACKER_CREATE_INFO: i32 = 1000326001;
pub const TYPE_EYE_GAZE_DATA_INFO: i32 = 1000326002;
pub const TYPE_EYE_GAZE_DATA: i32 = 1000326003;
pub const TYPE_SYSTEM_EYE_TRACKING_PROPERTIES: i32 = 1000326005;
pub const TYPE_EYE_GEOMETRIC_DATA_INFO: i32 = 1000326009;
pub const TYPE_EYE_GEOMETRIC_DATA: i32 = 1000326010;

/// A structure type of this extension (one of the `TYPE_*` values).
pub fn structure_type(raw: i32) -> sys::StructureType {
    sys::StructureType::from_raw(raw)
}

/// `XrEyePositionHTC`: arrays are indexed left (0), right (1).
pub const EYE_LEFT: usize = 0;
pub const EYE_RIGHT: usize = 1;

/// `XrEyeTrackerHTC`, an opaque handle.
pub type EyeTracker = u64;

/// `XrSystemEyeTrackingPropertiesHTC`, chained to `XrSystemProperties`.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct SystemEyeTrackingProperties {
    pub ty: sys::StructureType,
    pub next: *mut c_void,
    pub supports_eye_tracking: sys::Bool32,
}

/// `XrEyeTrackerCreateInfoHTC`.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct EyeTrackerCreateInfo {
    pub ty: sys::StructureType,
    pub next: *const c_void,
}

/// `XrEyeGazeDataInfoHTC`.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct EyeGazeDataInfo {
    pub ty: sys::StructureType,
    pub next: *const c_void,
    pub base_space: sys::Space,
    pub time: sys::Time,
}

/// `XrSingleEyeGazeDataHTC`: the gaze is the pose's −z axis.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct SingleEyeGazeData {
    pub is_valid: sys::Bool32,
    pub gaze_pose: sys::Posef,
}

/// `XrEyeGazeDataHTC`.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct EyeGazeData {
    pub ty: sys::StructureType,
    pub next: *mut c_void,
    pub time: sys::Time,
    pub gaze: [SingleEyeGazeData; 2],
}

/// `XrEyeGeometricDataInfoHTC`.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct EyeGeometricDataInfo {
    pub ty: sys::StructureType,
    pub next: *const c_void,
}

/// `XrSingleEyeGeometricDataHTC`: openness 0 (closed) to 1 (open).
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct SingleEyeGeometricData {
    pub is_valid: sys::Bool32,
    pub eye_openness: f32,
    pub eye_wide: f32,
    pub eye_squeeze: f32,
}

/// `XrEyeGeometricDataHTC`.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct EyeGeometricData {
    pub ty: sys::StructureType,
    pub next: *mut c_void,
    pub time: sys::Time,
    pub eye_geometric_data: [SingleEyeGeometricData; 2],
}

pub type CreateEyeTracker = unsafe extern "system" fn(
    session: sys::Session,
    create_info: *const EyeTrackerCreateInfo,
    eye_tracker: *mut EyeTracker,
) -> sys::Result;
pub type DestroyEyeTracker = unsafe extern "system" fn(eye_tracker: EyeTracker) -> sys::Result;
pub type GetEyeGazeData = unsafe extern "system" fn(
    eye_tracker: EyeTracker,
    info: *const EyeGazeDataInfo,
    data: *mut EyeGazeData,
) -> sys::Result;
pub type GetEyeGeometricData = unsafe extern "system" fn(
    eye_tracker: EyeTracker,
    info: *const EyeGeometricDataInfo,
    data: *mut EyeGeometricData,
) -> sys::Result;

/// The functions' names, for `xrGetInstanceProcAddr`.
pub const CREATE_EYE_TRACKER: &std::ffi::CStr = c"xrCreateEyeTrackerHTC";
pub const DESTROY_EYE_TRACKER: &std::ffi::CStr = c"xrDestroyEyeTrackerHTC";
pub const GET_EYE_GAZE_DATA: &std::ffi::CStr = c"xrGetEyeGazeDataHTC";
pub const GET_EYE_GEOMETRIC_DATA: &std::ffi::CStr = c"xrGetEyeGeometricDataHTC";

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::size_of;

    /// The sizes HTC's SDK layouts give on 64-bit targets.
    #[test]
    fn layouts_have_the_sdk_s_sizes() {
        assert_eq!(size_of::<SystemEyeTrackingProperties>(), 24);
        assert_eq!(size_of::<EyeTrackerCreateInfo>(), 16);
        assert_eq!(size_of::<EyeGazeDataInfo>(), 32);
        assert_eq!(size_of::<SingleEyeGazeData>(), 32);
        assert_eq!(size_of::<EyeGazeData>(), 88);
        assert_eq!(size_of::<SingleEyeGeometricData>(), 16);
        assert_eq!(size_of::<EyeGeometricData>(), 56);
    }
}
