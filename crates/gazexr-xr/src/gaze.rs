//! The operator's gaze from the runtime's eye tracker, through whichever of
//! three extensions the runtime offers (docs/design.md §3.1):
//!
//! - `XR_HTC_eye_tracker`: a gaze pose per eye with its validity, and each
//!   eye's openness (geometric data); the face's other weights from
//!   `XR_HTC_facial_tracking` (eye and lip expressions) where the runtime has it;
//! - `XR_FB_eye_tracking_social`: a gaze pose per eye with its validity and
//!   confidence; openness from `XR_FB_face_tracking2`'s eyes-closed weights
//!   where the runtime has it;
//! - `XR_EXT_eye_gaze_interaction`: one combined gaze pose (an action bound
//!   to `/user/eyes_ext/input/gaze_ext/pose`) and the sample's own time.
//!
//! Each gaze pose's −z axis is the gaze ray ([`ray_from_pose`], pure). This
//! module only reports what the tracker says now; what to do without a
//! sample, and how a combined ray becomes two, is the app's.

use std::ffi::c_void;
use std::ptr;

use gazexr_core::Stereo;
use gazexr_xr_htc as htc;
use glam::DVec3;
use openxr as xr;
use xr::sys;
use xr::sys::Handle as _;

use super::{GazeRay, Pose, XrError};

const PROFILE: &str = "/interaction_profiles/ext/eye_gaze_interaction";
const GAZE_POSE: &str = "/user/eyes_ext/input/gaze_ext/pose";

/// An eye-tracking extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackerKind {
    Htc,
    Fb,
    Ext,
}

impl TrackerKind {
    /// Per-eye trackers first: they give vergence from the operator's own eyes.
    pub const PREFERENCE: [TrackerKind; 3] = [TrackerKind::Htc, TrackerKind::Fb, TrackerKind::Ext];

    /// As traces and configs name it.
    pub fn name(self) -> &'static str {
        match self {
            TrackerKind::Htc => "htc",
            TrackerKind::Fb => "fb",
            TrackerKind::Ext => "ext",
        }
    }

    pub fn extension(self) -> &'static str {
        match self {
            TrackerKind::Htc => htc::EXTENSION_NAME,
            TrackerKind::Fb => "XR_FB_eye_tracking_social",
            TrackerKind::Ext => "XR_EXT_eye_gaze_interaction",
        }
    }
}

/// What a tracker gives: a ray per eye, or one combined ray.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GazeRays {
    /// `None` for an eye without a valid sample now.
    PerEye(Stereo<Option<GazeRay>>),
    /// `None` without a valid sample now.
    Combined(Option<GazeRay>),
}

/// One frame's reading of the eye tracker, in the quads' space.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GazeReading {
    pub tracker: TrackerKind,
    pub rays: GazeRays,
    /// The operator's eyes (the views' positions) in the same space, where
    /// the runtime located them.
    pub eye_origins_m: Option<Stereo<DVec3>>,
    /// Each eye's openness, 0 (closed) to 1 (open), where the tracker reports it.
    pub openness: Stereo<Option<f64>>,
    /// When the tracker took the sample, seconds on the runtime's clock,
    /// where it says.
    pub sample_time_s: Option<f64>,
    /// The runtime's clock when the reading was taken (`XR_KHR_convert_timespec_time`),
    /// where the runtime can say; else the sample is dated against the display time.
    pub runtime_now_s: Option<f64>,
    /// Whether the rays are in the headset's own frame (VIEW); else LOCAL.
    pub head_locked: bool,
    /// The headset (VIEW) in LOCAL at the sample's own time, where the
    /// runtime located it: the head the rays were taken in (DESIGN §8).
    pub local_from_view_at_sample: Option<Pose>,
    /// The face tracker's weights this frame, where it gave valid ones (DESIGN §9).
    pub face: Option<FaceWeights>,
}

/// One frame's face weights, as the tracker's extension gives them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FaceWeights {
    /// `XR_FB_face_tracking2`'s `XrFaceExpression2FB` weights.
    Fb([f32; FACE_EXPRESSIONS]),
    /// `XR_HTC_facial_tracking`'s weights: the eye tracker's by
    /// `XrEyeExpressionHTC`, the lip tracker's by `XrLipExpressionHTC`, each
    /// where that tracker is there and active now (at least one is).
    Htc {
        eye: Option<[f32; HTC_EYE_EXPRESSIONS]>,
        lip: Option<[f32; HTC_LIP_EXPRESSIONS]>,
    },
}

impl FaceWeights {
    /// The HTC weights of the parts read; `None` where neither part gave any.
    pub fn htc(
        eye: Option<[f32; HTC_EYE_EXPRESSIONS]>,
        lip: Option<[f32; HTC_LIP_EXPRESSIONS]>,
    ) -> Option<FaceWeights> {
        (eye.is_some() || lip.is_some()).then_some(FaceWeights::Htc { eye, lip })
    }
}

/// The gaze ray of a gaze pose: origin at the pose, direction along its −z axis.
pub(crate) fn ray_from_pose(space_from_gaze: &Pose) -> GazeRay {
    GazeRay {
        origin_m: space_from_gaze.translation_m,
        direction: (space_from_gaze.rotation * DVec3::NEG_Z).normalize(),
    }
}

fn time_s(time: xr::Time) -> Option<f64> {
    (time.as_nanos() > 0).then(|| time.as_nanos() as f64 * 1e-9)
}

fn check(result: sys::Result) -> Result<(), XrError> {
    if result.into_raw() < 0 {
        Err(XrError::Xr(result))
    } else {
        Ok(())
    }
}

/// A lost session or instance stays an error; any other failure is kept in
/// `failed` (the first) and the reading goes on without that part.
pub(crate) fn keep_lost(e: XrError, failed: &mut Option<XrError>) -> Result<(), XrError> {
    let lost = matches!(
        &e,
        XrError::Xr(r) if *r == sys::Result::ERROR_SESSION_LOST || *r == sys::Result::ERROR_INSTANCE_LOST
    );
    if lost {
        return Err(e);
    }
    failed.get_or_insert(e);
    Ok(())
}

/// The runtime's clock now, seconds, through `XR_KHR_convert_timespec_time`.
pub(crate) fn runtime_now_s(instance: &xr::Instance) -> Option<f64> {
    let convert = instance.exts().khr_convert_timespec_time?;
    let mut now = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `now` is a valid timespec to write; CLOCK_MONOTONIC always exists on Linux.
    if unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut now) } != 0 {
        return None;
    }
    let mut time = xr::Time::from_nanos(0);
    // SAFETY: a valid instance with the extension enabled; both pointers live through the call.
    let r = unsafe { (convert.convert_timespec_time_to_time)(instance.as_raw(), &now, &mut time) };
    (r.into_raw() >= 0).then(|| time.as_nanos() as f64 * 1e-9)
}

/// Which trackers the system has behind the enabled extensions (the
/// system properties each extension chains), whether FB face tracking
/// can see the eyes, and which of HTC's facial trackers it has.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct SystemTrackers {
    pub htc: bool,
    pub fb: bool,
    pub fb_face: bool,
    pub htc_face: HtcFacial,
    pub ext: bool,
}

/// `XrSystemFacialTrackingPropertiesHTC`: which facial trackers the system has.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct HtcFacial {
    pub eye: bool,
    pub lip: bool,
}

impl SystemTrackers {
    pub fn has(&self, kind: TrackerKind) -> bool {
        match kind {
            TrackerKind::Htc => self.htc,
            TrackerKind::Fb => self.fb,
            TrackerKind::Ext => self.ext,
        }
    }
}

/// The enabled extensions whose system properties say whether a tracker is there.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct EnabledTrackers {
    pub htc: bool,
    pub fb: bool,
    pub fb_face: bool,
    pub htc_face: bool,
    pub ext: bool,
}

/// One `xrGetSystemProperties` call with the properties of each enabled
/// tracker extension chained (a struct of an extension not enabled must not be).
pub(crate) fn system_trackers(
    instance: &xr::Instance,
    system: xr::SystemId,
    enabled: EnabledTrackers,
) -> Result<SystemTrackers, XrError> {
    let mut ext = sys::SystemEyeGazeInteractionPropertiesEXT {
        ty: sys::SystemEyeGazeInteractionPropertiesEXT::TYPE,
        next: ptr::null_mut(),
        supports_eye_gaze_interaction: sys::FALSE,
    };
    let mut fb = sys::SystemEyeTrackingPropertiesFB {
        ty: sys::SystemEyeTrackingPropertiesFB::TYPE,
        next: ptr::null_mut(),
        supports_eye_tracking: sys::FALSE,
    };
    let mut face = sys::SystemFaceTrackingProperties2FB {
        ty: sys::SystemFaceTrackingProperties2FB::TYPE,
        next: ptr::null_mut(),
        supports_visual_face_tracking: sys::FALSE,
        supports_audio_face_tracking: sys::FALSE,
    };
    let mut htc_props = htc::SystemEyeTrackingProperties {
        ty: htc::structure_type(htc::TYPE_SYSTEM_EYE_TRACKING_PROPERTIES),
        next: ptr::null_mut(),
        supports_eye_tracking: sys::FALSE,
    };
    let mut htc_face = sys::SystemFacialTrackingPropertiesHTC {
        ty: sys::SystemFacialTrackingPropertiesHTC::TYPE,
        next: ptr::null_mut(),
        support_eye_facial_tracking: sys::FALSE,
        support_lip_facial_tracking: sys::FALSE,
    };
    let mut chain: *mut c_void = ptr::null_mut();
    if enabled.ext {
        ext.next = chain;
        chain = &mut ext as *mut _ as *mut c_void;
    }
    if enabled.fb {
        fb.next = chain;
        chain = &mut fb as *mut _ as *mut c_void;
    }
    if enabled.fb_face {
        face.next = chain;
        chain = &mut face as *mut _ as *mut c_void;
    }
    if enabled.htc {
        htc_props.next = chain;
        chain = &mut htc_props as *mut _ as *mut c_void;
    }
    if enabled.htc_face {
        htc_face.next = chain;
        chain = &mut htc_face as *mut _ as *mut c_void;
    }
    // SAFETY: a zeroed XrSystemProperties is a valid output struct once `ty` and `next` are
    // set; every struct in the chain lives through the call.
    let mut props: sys::SystemProperties = unsafe { std::mem::zeroed() };
    props.ty = sys::SystemProperties::TYPE;
    props.next = chain;
    // SAFETY: valid instance and system handles; the chain is well formed.
    check(unsafe { (instance.fp().get_system_properties)(instance.as_raw(), system, &mut props) })?;
    Ok(SystemTrackers {
        htc: enabled.htc && htc_props.supports_eye_tracking == sys::TRUE,
        fb: enabled.fb && fb.supports_eye_tracking == sys::TRUE,
        fb_face: enabled.fb_face && face.supports_visual_face_tracking == sys::TRUE,
        htc_face: HtcFacial {
            eye: enabled.htc_face && htc_face.support_eye_facial_tracking == sys::TRUE,
            lip: enabled.htc_face && htc_face.support_lip_facial_tracking == sys::TRUE,
        },
        ext: enabled.ext && ext.supports_eye_gaze_interaction == sys::TRUE,
    })
}

/// The eye tracker of one session.
pub(crate) enum EyeTracker {
    Ext(ExtGaze),
    Fb(FbGaze),
    Htc(HtcGaze),
}

impl EyeTracker {
    /// The first tracker of `preference` that the system has and that can
    /// be made; a runtime that lists one and then refuses it (permissions,
    /// a missing device) falls through to the next, then to none. Each
    /// refusal goes to `log`.
    pub fn new<G>(
        entry: &xr::Entry,
        instance: &xr::Instance,
        session: &xr::Session<G>,
        set: &xr::ActionSet,
        system: SystemTrackers,
        preference: &[TrackerKind],
        log: &mut dyn FnMut(String),
    ) -> Option<Self> {
        for kind in preference.iter().copied().filter(|k| system.has(*k)) {
            let made = match kind {
                TrackerKind::Ext => ExtGaze::new(instance, set).map(EyeTracker::Ext),
                TrackerKind::Fb => {
                    FbGaze::new(instance, session, system.fb_face, log).map(EyeTracker::Fb)
                }
                TrackerKind::Htc => HtcGaze::new(entry, instance, session, system.htc_face, log)
                    .map(EyeTracker::Htc),
            };
            match made {
                Ok(tracker) => return Some(tracker),
                Err(e) => log(format!(
                    "{} listed but not usable ({}); trying the next eye tracker",
                    kind.extension(),
                    gazexr_sync::error_chain(&e)
                )),
            }
        }
        None
    }

    pub fn kind(&self) -> TrackerKind {
        match self {
            EyeTracker::Ext(_) => TrackerKind::Ext,
            EyeTracker::Fb(_) => TrackerKind::Fb,
            EyeTracker::Htc(_) => TrackerKind::Htc,
        }
    }

    /// The tracker's reading in `space` at `time`. A failing call is no
    /// sample this frame, not the end of the session (the error is returned
    /// beside the reading for the caller to count and log); only a lost
    /// session or instance is an error.
    pub fn read<G>(
        &self,
        session: &xr::Session<G>,
        space: &xr::Space,
        time: xr::Time,
    ) -> Result<(GazeReading, Option<XrError>), XrError> {
        let none = Stereo::new(None, None);
        let no_rays = match self {
            EyeTracker::Ext(_) => GazeRays::Combined(None),
            _ => GazeRays::PerEye(Stereo::new(None, None)),
        };
        let gaze = match self {
            EyeTracker::Ext(g) => g
                .locate(session, space, time)
                .map(|(r, t)| (GazeRays::Combined(r), t)),
            EyeTracker::Fb(g) => g.gazes(space, time).map(|(r, t)| (GazeRays::PerEye(r), t)),
            EyeTracker::Htc(g) => g.gazes(space, time).map(|(r, t)| (GazeRays::PerEye(r), t)),
        };
        let mut failed = None;
        let (rays, sample_time_s) =
            gaze.or_else(|e| keep_lost(e, &mut failed).map(|()| (no_rays, None)))?;
        let (openness, face) = match self {
            EyeTracker::Ext(_) => (none, None),
            EyeTracker::Fb(g) => g
                .face(time)
                .or_else(|e| keep_lost(e, &mut failed).map(|()| (none, None)))?,
            // Openness and the facial weights are apart: either failing leaves the other.
            EyeTracker::Htc(g) => (
                g.openness()
                    .or_else(|e| keep_lost(e, &mut failed).map(|()| none))?,
                g.face(time, &mut failed)?,
            ),
        };
        let reading = GazeReading {
            tracker: self.kind(),
            rays,
            eye_origins_m: None,
            openness,
            sample_time_s,
            runtime_now_s: None,
            head_locked: true,
            local_from_view_at_sample: None,
            face,
        };
        Ok((reading, failed))
    }
}

/// `XR_EXT_eye_gaze_interaction`: the gaze action (in the session's one
/// action set) and its space.
pub(crate) struct ExtGaze {
    // Drop order: the space before the action.
    space: Option<xr::Space>,
    action: xr::Action<xr::Posef>,
}

impl ExtGaze {
    /// Create the action in `set` and suggest its binding; the session
    /// attaches the set (once per session, with the avatar's actions) and
    /// then calls [`Self::attached`].
    fn new(instance: &xr::Instance, set: &xr::ActionSet) -> Result<Self, XrError> {
        let action = set.create_action::<xr::Posef>("eye_gaze", "Eye gaze", &[])?;
        instance.suggest_interaction_profile_bindings(
            instance.string_to_path(PROFILE)?,
            &[xr::Binding::new(
                &action,
                instance.string_to_path(GAZE_POSE)?,
            )],
        )?;
        Ok(Self {
            space: None,
            action,
        })
    }

    /// The gaze's space, once the set is attached to `session`.
    pub(crate) fn attached<G>(&mut self, session: &xr::Session<G>) -> Result<(), XrError> {
        self.space = Some(self.action.create_space(
            session,
            xr::Path::NULL,
            xr::Posef::IDENTITY,
        )?);
        Ok(())
    }

    /// The combined gaze in `space` at `time` and the sample's own time
    /// (`XrEyeGazeSampleTimeEXT`), after the session's `xrSyncActions` of
    /// the frame; no ray when the action is not active (no device) or the
    /// pose is not valid and tracked now.
    fn locate<G>(
        &self,
        session: &xr::Session<G>,
        space: &xr::Space,
        time: xr::Time,
    ) -> Result<(Option<GazeRay>, Option<f64>), XrError> {
        let Some(gaze_space) = &self.space else {
            return Ok((None, None));
        };
        if !self.action.is_active(session, xr::Path::NULL)? {
            return Ok((None, None));
        }
        let mut sample_time = sys::EyeGazeSampleTimeEXT {
            ty: sys::EyeGazeSampleTimeEXT::TYPE,
            next: ptr::null_mut(),
            time: xr::Time::from_nanos(0),
        };
        // SAFETY: a zeroed XrSpaceLocation is a valid output struct once `ty` and `next` are set.
        let mut location: sys::SpaceLocation = unsafe { std::mem::zeroed() };
        location.ty = sys::SpaceLocation::TYPE;
        location.next = &mut sample_time as *mut _ as *mut c_void;
        // SAFETY: valid space handles of this session; the output chain lives through the call.
        check(unsafe {
            (session.instance().fp().locate_space)(
                gaze_space.as_raw(),
                space.as_raw(),
                time,
                &mut location,
            )
        })?;
        let needed = xr::SpaceLocationFlags::ORIENTATION_VALID
            | xr::SpaceLocationFlags::POSITION_VALID
            | xr::SpaceLocationFlags::ORIENTATION_TRACKED;
        if !location.location_flags.contains(needed) {
            return Ok((None, None));
        }
        let ray = ray_from_pose(&Pose::from_xr(&location.pose));
        Ok((Some(ray), time_s(sample_time.time)))
    }
}

/// `XR_FACE_EXPRESSION2_COUNT_FB`: the weights `XR_FB_face_tracking2` fills.
pub const FACE_EXPRESSIONS: usize = 70;

/// `XR_FACIAL_EXPRESSION_EYE_COUNT_HTC`: the weights an HTC eye facial tracker fills.
pub const HTC_EYE_EXPRESSIONS: usize = sys::FACIAL_EXPRESSION_EYE_COUNT_HTC;

/// `XR_FACIAL_EXPRESSION_LIP_COUNT_HTC`: the weights an HTC lip facial tracker fills.
pub const HTC_LIP_EXPRESSIONS: usize = sys::FACIAL_EXPRESSION_LIP_COUNT_HTC;

/// `XR_FB_eye_tracking_social`, with `XR_FB_face_tracking2` for openness.
pub(crate) struct FbGaze {
    tracker: sys::EyeTrackerFB,
    fns: xr::raw::EyeTrackingSocialFB,
    face: Option<(sys::FaceTracker2FB, xr::raw::FaceTracking2FB)>,
}

impl FbGaze {
    fn new<G>(
        instance: &xr::Instance,
        session: &xr::Session<G>,
        with_face: bool,
        log: &mut dyn FnMut(String),
    ) -> Result<Self, XrError> {
        let fns = instance
            .exts()
            .fb_eye_tracking_social
            .ok_or_else(|| XrError::Unsupported("XR_FB_eye_tracking_social not loaded".into()))?;
        let info = sys::EyeTrackerCreateInfoFB {
            ty: sys::EyeTrackerCreateInfoFB::TYPE,
            next: ptr::null(),
        };
        let mut tracker = sys::EyeTrackerFB::NULL;
        // SAFETY: a valid session; `info` and `tracker` live through the call.
        check(unsafe { (fns.create_eye_tracker)(session.as_raw(), &info, &mut tracker) })?;
        // Without face tracking the gaze still works, only openness is not known.
        let face = match (with_face, instance.exts().fb_face_tracking2) {
            (true, Some(face_fns)) => match Self::face_tracker(session, &face_fns) {
                Ok(face) => Some((face, face_fns)),
                Err(e) => {
                    log(format!(
                        "XR_FB_face_tracking2 not usable ({}); no eye openness",
                        gazexr_sync::error_chain(&e)
                    ));
                    None
                }
            },
            _ => None,
        };
        Ok(Self { tracker, fns, face })
    }

    fn face_tracker<G>(
        session: &xr::Session<G>,
        fns: &xr::raw::FaceTracking2FB,
    ) -> Result<sys::FaceTracker2FB, XrError> {
        let mut sources = [sys::FaceTrackingDataSource2FB::VISUAL];
        let info = sys::FaceTrackerCreateInfo2FB {
            ty: sys::FaceTrackerCreateInfo2FB::TYPE,
            next: ptr::null(),
            face_expression_set: sys::FaceExpressionSet2FB::DEFAULT,
            requested_data_source_count: 1,
            requested_data_sources: sources.as_mut_ptr(),
        };
        let mut tracker = sys::FaceTracker2FB::NULL;
        // SAFETY: a valid session; `info`, `sources` and `tracker` live through the call.
        check(unsafe { (fns.create_face_tracker2)(session.as_raw(), &info, &mut tracker) })?;
        Ok(tracker)
    }

    fn gazes(
        &self,
        space: &xr::Space,
        time: xr::Time,
    ) -> Result<(Stereo<Option<GazeRay>>, Option<f64>), XrError> {
        let info = sys::EyeGazesInfoFB {
            ty: sys::EyeGazesInfoFB::TYPE,
            next: ptr::null(),
            base_space: space.as_raw(),
            time,
        };
        // SAFETY: all-zero is a valid XrEyeGazesFB output struct once `ty` is set.
        let mut gazes: sys::EyeGazesFB = unsafe { std::mem::zeroed() };
        gazes.ty = sys::EyeGazesFB::TYPE;
        // SAFETY: a valid tracker and space; `info` and `gazes` live through the call.
        check(unsafe { (self.fns.get_eye_gazes)(self.tracker, &info, &mut gazes) })?;
        let rays = Stereo::new(gazes.gaze[0], gazes.gaze[1]).map(|_, g| {
            (g.is_valid == sys::TRUE).then(|| ray_from_pose(&Pose::from_xr(&g.gaze_pose)))
        });
        Ok((rays, time_s(gazes.time)))
    }

    /// Openness as `1 − eyes-closed weight`, and all the weights, where
    /// face tracking gives valid ones.
    #[allow(clippy::type_complexity)]
    fn face(&self, time: xr::Time) -> Result<(Stereo<Option<f64>>, Option<FaceWeights>), XrError> {
        let none = (Stereo::new(None, None), None);
        let Some((tracker, fns)) = &self.face else {
            return Ok(none);
        };
        // Arrays on the stack: this runs every frame.
        let mut weights = [0f32; FACE_EXPRESSIONS];
        let mut confidences = [0f32; 2];
        let count = FACE_EXPRESSIONS;
        let info = sys::FaceExpressionInfo2FB {
            ty: sys::FaceExpressionInfo2FB::TYPE,
            next: ptr::null(),
            time,
        };
        // SAFETY: all-zero is a valid output struct once `ty` and the arrays are set.
        let mut out: sys::FaceExpressionWeights2FB = unsafe { std::mem::zeroed() };
        out.ty = sys::FaceExpressionWeights2FB::TYPE;
        out.weight_count = count as u32;
        out.weights = weights.as_mut_ptr();
        out.confidence_count = confidences.len() as u32;
        out.confidences = confidences.as_mut_ptr();
        // SAFETY: a valid face tracker; the arrays hold the counts given.
        check(unsafe { (fns.get_face_expression_weights2)(*tracker, &info, &mut out) })?;
        if out.is_valid != sys::TRUE {
            return Ok(none);
        }
        let openness = |e: sys::FaceExpression2FB| 1.0 - f64::from(weights[e.into_raw() as usize]);
        Ok((
            Stereo::new(
                Some(openness(sys::FaceExpression2FB::EYES_CLOSED_L)),
                Some(openness(sys::FaceExpression2FB::EYES_CLOSED_R)),
            ),
            Some(FaceWeights::Fb(weights)),
        ))
    }
}

impl Drop for FbGaze {
    fn drop(&mut self) {
        // SAFETY: the handles were created by this value and are destroyed once.
        unsafe {
            if let Some((tracker, fns)) = &self.face {
                (fns.destroy_face_tracker2)(*tracker);
            }
            (self.fns.destroy_eye_tracker)(self.tracker);
        }
    }
}

/// `XR_HTC_eye_tracker`, loaded by name (it is not in the Khronos registry),
/// with `XR_HTC_facial_tracking` for the rest of the face where the system has it.
pub(crate) struct HtcGaze {
    tracker: htc::EyeTracker,
    destroy: htc::DestroyEyeTracker,
    get_gaze: htc::GetEyeGazeData,
    get_geometric: htc::GetEyeGeometricData,
    face: Option<HtcFace>,
}

impl HtcGaze {
    fn new<G>(
        entry: &xr::Entry,
        instance: &xr::Instance,
        session: &xr::Session<G>,
        facial: HtcFacial,
        log: &mut dyn FnMut(String),
    ) -> Result<Self, XrError> {
        let load = |name: &std::ffi::CStr| -> Result<unsafe extern "system" fn(), XrError> {
            let mut f: Option<sys::pfn::VoidFunction> = None;
            // SAFETY: a valid instance and a NUL-terminated name; `f` lives through the call.
            check(unsafe {
                (entry.fp().get_instance_proc_addr)(instance.as_raw(), name.as_ptr(), &mut f)
            })?;
            f.ok_or(XrError::Xr(sys::Result::ERROR_FUNCTION_UNSUPPORTED))
        };
        // SAFETY: each name's function has the signature its type declares (HTC's SDK).
        let (create, destroy, get_gaze, get_geometric) = unsafe {
            (
                std::mem::transmute::<sys::pfn::VoidFunction, htc::CreateEyeTracker>(load(
                    htc::CREATE_EYE_TRACKER,
                )?),
                std::mem::transmute::<sys::pfn::VoidFunction, htc::DestroyEyeTracker>(load(
                    htc::DESTROY_EYE_TRACKER,
                )?),
                std::mem::transmute::<sys::pfn::VoidFunction, htc::GetEyeGazeData>(load(
                    htc::GET_EYE_GAZE_DATA,
                )?),
                std::mem::transmute::<sys::pfn::VoidFunction, htc::GetEyeGeometricData>(load(
                    htc::GET_EYE_GEOMETRIC_DATA,
                )?),
            )
        };
        let info = htc::EyeTrackerCreateInfo {
            ty: htc::structure_type(htc::TYPE_EYE_TRACKER_CREATE_INFO),
            next: ptr::null(),
        };
        let mut tracker: htc::EyeTracker = 0;
        // SAFETY: a valid session; `info` and `tracker` live through the call.
        check(unsafe { create(session.as_raw(), &info, &mut tracker) })?;
        // After the eye tracker, so that a failure above leaves no facial tracker behind.
        let face = HtcFace::new(instance, session, facial, log);
        Ok(Self {
            tracker,
            destroy,
            get_gaze,
            get_geometric,
            face,
        })
    }

    fn gazes(
        &self,
        space: &xr::Space,
        time: xr::Time,
    ) -> Result<(Stereo<Option<GazeRay>>, Option<f64>), XrError> {
        let info = htc::EyeGazeDataInfo {
            ty: htc::structure_type(htc::TYPE_EYE_GAZE_DATA_INFO),
            next: ptr::null(),
            base_space: space.as_raw(),
            time,
        };
        // SAFETY: all-zero is a valid output struct once `ty` is set.
        let mut data: htc::EyeGazeData = unsafe { std::mem::zeroed() };
        data.ty = htc::structure_type(htc::TYPE_EYE_GAZE_DATA);
        // SAFETY: a valid tracker and space; `info` and `data` live through the call.
        check(unsafe { (self.get_gaze)(self.tracker, &info, &mut data) })?;
        let eye = |i: usize| {
            let g = data.gaze[i];
            (g.is_valid == sys::TRUE).then(|| ray_from_pose(&Pose::from_xr(&g.gaze_pose)))
        };
        Ok((
            Stereo::new(eye(htc::EYE_LEFT), eye(htc::EYE_RIGHT)),
            time_s(data.time),
        ))
    }

    fn openness(&self) -> Result<Stereo<Option<f64>>, XrError> {
        let info = htc::EyeGeometricDataInfo {
            ty: htc::structure_type(htc::TYPE_EYE_GEOMETRIC_DATA_INFO),
            next: ptr::null(),
        };
        // SAFETY: all-zero is a valid output struct once `ty` is set.
        let mut data: htc::EyeGeometricData = unsafe { std::mem::zeroed() };
        data.ty = htc::structure_type(htc::TYPE_EYE_GEOMETRIC_DATA);
        // SAFETY: a valid tracker; `info` and `data` live through the call.
        check(unsafe { (self.get_geometric)(self.tracker, &info, &mut data) })?;
        let eye = |i: usize| {
            let g = data.eye_geometric_data[i];
            (g.is_valid == sys::TRUE).then_some(f64::from(g.eye_openness))
        };
        Ok(Stereo::new(eye(htc::EYE_LEFT), eye(htc::EYE_RIGHT)))
    }

    /// The facial trackers' weights at `time`, where there are any. The
    /// eye tracker's openness stays the reading's openness: it is measured
    /// geometry, where the blink weights are a blend shape for avatars, and
    /// the gaze's blink rule reads it; the facial weights feed the face's
    /// other signals. A part whose call fails is absent, the first such
    /// error kept in `failed`.
    fn face(
        &self,
        time: xr::Time,
        failed: &mut Option<XrError>,
    ) -> Result<Option<FaceWeights>, XrError> {
        let Some(face) = &self.face else {
            return Ok(None);
        };
        let eye = match face.eye {
            Some(t) => face
                .expressions::<HTC_EYE_EXPRESSIONS>(t, time)
                .or_else(|e| keep_lost(e, failed).map(|()| None))?,
            None => None,
        };
        let lip = match face.lip {
            Some(t) => face
                .expressions::<HTC_LIP_EXPRESSIONS>(t, time)
                .or_else(|e| keep_lost(e, failed).map(|()| None))?,
            None => None,
        };
        Ok(FaceWeights::htc(eye, lip))
    }
}

/// `XR_HTC_facial_tracking`: an eye and a lip facial tracker, each where the
/// system has it and the runtime made it.
struct HtcFace {
    fns: xr::raw::FacialTrackingHTC,
    eye: Option<sys::FacialTrackerHTC>,
    lip: Option<sys::FacialTrackerHTC>,
}

impl HtcFace {
    /// `None` without the extension's functions or with neither tracker made;
    /// a tracker the runtime refuses is one line in `log` (the gaze goes on).
    fn new<G>(
        instance: &xr::Instance,
        session: &xr::Session<G>,
        facial: HtcFacial,
        log: &mut dyn FnMut(String),
    ) -> Option<Self> {
        if !(facial.eye || facial.lip) {
            return None;
        }
        let fns = instance.exts().htc_facial_tracking?;
        let mut make = |wanted: bool, kind: sys::FacialTrackingTypeHTC, part: &str| {
            if !wanted {
                return None;
            }
            let info = sys::FacialTrackerCreateInfoHTC {
                ty: sys::FacialTrackerCreateInfoHTC::TYPE,
                next: ptr::null(),
                facial_tracking_type: kind,
            };
            let mut tracker = sys::FacialTrackerHTC::NULL;
            // SAFETY: a valid session; `info` and `tracker` live through the call.
            let made = check(unsafe {
                (fns.create_facial_tracker)(session.as_raw(), &info, &mut tracker)
            });
            match made {
                Ok(()) => Some(tracker),
                Err(e) => {
                    log(format!(
                        "XR_HTC_facial_tracking: no {part} tracker ({}); the gaze goes on without it",
                        gazexr_sync::error_chain(&e)
                    ));
                    None
                }
            }
        };
        let eye = make(facial.eye, sys::FacialTrackingTypeHTC::EYE_DEFAULT, "eye");
        let lip = make(facial.lip, sys::FacialTrackingTypeHTC::LIP_DEFAULT, "lip");
        let parts: Vec<&str> = [(eye, "eye"), (lip, "lip")]
            .iter()
            .filter_map(|(t, part)| t.map(|_| *part))
            .collect();
        if !parts.is_empty() {
            log(format!(
                "XR_HTC_facial_tracking in use: {} expressions",
                parts.join(" and ")
            ));
        }
        (eye.is_some() || lip.is_some()).then_some(Self { fns, eye, lip })
    }

    /// One tracker's `N` weights at `time`; `None` while it is not active.
    fn expressions<const N: usize>(
        &self,
        tracker: sys::FacialTrackerHTC,
        time: xr::Time,
    ) -> Result<Option<[f32; N]>, XrError> {
        // On the stack: this runs every frame.
        let mut weights = [0f32; N];
        let mut out = sys::FacialExpressionsHTC {
            ty: sys::FacialExpressionsHTC::TYPE,
            next: ptr::null(),
            is_active: sys::FALSE,
            // The time asked for ("on a given time": the call has no other
            // place for it); the runtime may write the sample's own back.
            sample_time: time,
            expression_count: N as u32,
            expression_weightings: weights.as_mut_ptr(),
        };
        // SAFETY: a valid facial tracker; `weights` holds the `N` entries `out` says.
        check(unsafe { (self.fns.get_facial_expressions)(tracker, &mut out) })?;
        Ok((out.is_active == sys::TRUE).then_some(weights))
    }
}

impl Drop for HtcFace {
    fn drop(&mut self) {
        for tracker in [self.eye, self.lip].into_iter().flatten() {
            // SAFETY: a tracker made by this value, destroyed once.
            unsafe {
                (self.fns.destroy_facial_tracker)(tracker);
            }
        }
    }
}

impl Drop for HtcGaze {
    fn drop(&mut self) {
        // SAFETY: the tracker was created by this value and is destroyed once.
        unsafe {
            (self.destroy)(self.tracker);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DQuat;

    #[test]
    fn identity_pose_looks_forward() {
        let ray = ray_from_pose(&Pose::IDENTITY);
        assert_eq!(ray.direction, DVec3::new(0.0, 0.0, -1.0));
        assert_eq!(ray.origin_m, DVec3::ZERO);
    }

    #[test]
    fn yaw_left_turns_the_ray_left() {
        // +30° about +y (right-handed, y up) turns -z towards -x: the operator looks left.
        let pose = Pose {
            rotation: DQuat::from_rotation_y(30f64.to_radians()),
            translation_m: DVec3::new(0.01, 0.0, 0.0),
        };
        let ray = ray_from_pose(&pose);
        let (s, c) = 30f64.to_radians().sin_cos();
        assert!((ray.direction - DVec3::new(-s, 0.0, -c)).length() < 1e-12);
        assert_eq!(ray.origin_m, DVec3::new(0.01, 0.0, 0.0));
    }

    #[test]
    fn the_face_weight_array_is_the_extension_s_count() {
        assert_eq!(
            FACE_EXPRESSIONS,
            sys::FaceExpression2FB::COUNT.into_raw() as usize
        );
    }

    #[test]
    fn the_htc_weight_arrays_are_the_extension_s_counts() {
        // The last enum value of each set is the count less one.
        assert_eq!(
            HTC_EYE_EXPRESSIONS,
            sys::EyeExpressionHTC::RIGHT_UP.into_raw() as usize + 1
        );
        assert_eq!(
            HTC_LIP_EXPRESSIONS,
            sys::LipExpressionHTC::TONGUE_DOWNLEFT_MORPH.into_raw() as usize + 1
        );
    }

    #[test]
    fn htc_weights_need_one_part_at_least() {
        assert_eq!(FaceWeights::htc(None, None), None);
        let mut lip = [0f32; HTC_LIP_EXPRESSIONS];
        lip[3] = 0.5;
        assert_eq!(
            FaceWeights::htc(None, Some(lip)),
            Some(FaceWeights::Htc {
                eye: None,
                lip: Some(lip)
            })
        );
    }

    #[test]
    fn per_eye_trackers_come_first() {
        let system = SystemTrackers {
            htc: false,
            fb: true,
            fb_face: false,
            htc_face: HtcFacial::default(),
            ext: true,
        };
        let first = TrackerKind::PREFERENCE.iter().find(|k| system.has(**k));
        assert_eq!(first, Some(&TrackerKind::Fb));
    }
}
