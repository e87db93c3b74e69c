//! What the two viewers (the desktop `preview` and the `headset`) share:
//! each eye's camera image ([`EyeImages`]), the HUD's text lines
//! ([`HudLines`]) and a smoothed rate ([`RateMeter`]).
//!
//! It knows the compositor and the simulated cameras, not windows, OpenXR,
//! robots or the control loop: each viewer hands in what its frame shows.

use gazexr_core::fovea::WarpShaderParams;
use gazexr_core::{Eye, HeadAngles, JointAngles, NeckAngles, Stereo};
use gazexr_render::compositor::{Compositor, CompositorError, TextureId};
use gazexr_render::hud::pixels::EyeHudState;
use gazexr_render::hud::{common_lines, HudInput};
use gazexr_render::sim_cameras::SimCameras;
use image::RgbaImage;

/// One eye's shown camera frame, as the image source needs it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct EyeFrame<'a> {
    pub(crate) capture_t_s: f64,
    /// The joint angles the frame's content was captured at (what the
    /// simulated camera renders).
    pub(crate) content: JointAngles,
    /// The neck at that capture (the simulated camera looks out from it).
    pub(crate) neck_content: NeckAngles,
    /// How closed the eyelid was over the simulated camera at capture.
    pub(crate) eyelid_closed: f64,
    /// The robot's pixels, where it sends them.
    pub(crate) pixels: Option<&'a RgbaImage>,
    /// The gaze warp they were coded with (the long link's video): the
    /// compositor undoes it.
    pub(crate) warp: Option<WarpShaderParams>,
}

impl<'a> EyeFrame<'a> {
    /// The frame `shown`, with the robot's `pixels` (coded with `warp`)
    /// where it sent them.
    pub(crate) fn of(
        shown: &crate::gaze::ShownFrame,
        pixels: Option<&'a RgbaImage>,
        warp: Option<WarpShaderParams>,
    ) -> Self {
        Self {
            capture_t_s: shown.capture_t_s,
            content: shown.content,
            neck_content: shown.neck_content,
            eyelid_closed: shown.eyelid_closed,
            pixels,
            warp,
        }
    }
}

/// What one eye shows this frame.
#[derive(Debug, Clone, Copy)]
pub enum EyeImage<'a> {
    /// No frame shown yet.
    Nothing,
    /// The same capture as last time: what the eye holds stays.
    Unchanged,
    /// A new capture, with the robot's pixels.
    Pixels(&'a RgbaImage),
    /// A new capture, in the eye's texture (simulated, or the pixels uploaded).
    Texture(TextureId),
}

/// Why an eye's image could not be made.
#[derive(Debug, thiserror::Error)]
pub enum EyeImageError {
    /// The simulated cameras' render.
    #[error(transparent)]
    SimulatedCameras(CompositorError),
    /// The robot's pixels into the eye's texture.
    #[error(transparent)]
    Upload(CompositorError),
}

/// Each eye's camera image: the robot's pixels when the shown frame has
/// them, else the simulated camera's view at the frame's capture angles.
/// Work is done only for a capture the eye does not hold yet.
pub(crate) struct EyeImages {
    cameras: SimCameras,
    /// Capture time of what each eye holds now.
    held: Stereo<Option<f64>>,
    /// A mono robot's one camera: both eyes show its simulated view.
    mono: Option<Eye>,
    /// Per eye, a texture of the coded size for warped frames (the long
    /// link's video), made again when the size changes.
    coded: Stereo<Option<(TextureId, (u32, u32))>>,
    /// Whether each eye shows its coded texture now.
    showing_coded: Stereo<bool>,
}

impl EyeImages {
    pub(crate) fn new(cameras: SimCameras) -> Self {
        Self {
            cameras,
            held: Stereo::new(None, None),
            mono: None,
            coded: Stereo::new(None, None),
            showing_coded: Stereo::new(false, false),
        }
    }

    /// Warped frames (the long link's video) into their coded textures,
    /// sampled through the warp; only where uploading. Each eye's coded
    /// texture, where it shows one now.
    fn update_coded(
        &mut self,
        compositor: &mut Compositor,
        frames: &Stereo<Option<EyeFrame<'_>>>,
        fresh: &Stereo<bool>,
        upload: bool,
    ) -> Result<Stereo<Option<TextureId>>, EyeImageError> {
        let mut coded = Stereo::new(None, None);
        for eye in Eye::BOTH {
            if let Some(f) = frames[eye] {
                self.showing_coded[eye] = upload && f.warp.is_some() && f.pixels.is_some();
            }
            if let Some(EyeFrame {
                pixels: Some(img),
                warp: Some(warp),
                ..
            }) = frames[eye]
            {
                if upload && fresh[eye] {
                    coded[eye] = Some(
                        self.upload_coded(compositor, eye, img, warp)
                            .map_err(EyeImageError::Upload)?,
                    );
                } else if upload {
                    coded[eye] = self.coded[eye].map(|(id, _)| id);
                }
            }
        }
        Ok(coded)
    }

    /// Eye `eye`'s coded texture, of `img`'s size, holding `img` and its
    /// warp: what the compositor samples through the warp.
    fn upload_coded(
        &mut self,
        compositor: &mut Compositor,
        eye: Eye,
        img: &RgbaImage,
        warp: WarpShaderParams,
    ) -> Result<TextureId, CompositorError> {
        let size = img.dimensions();
        let id = match self.coded[eye] {
            Some((id, s)) if s == size => id,
            _ => {
                let id =
                    compositor.create_texture(size.0, size.1, &format!("{} coded", eye.name()))?;
                self.coded[eye] = Some((id, size));
                id
            }
        };
        compositor.update_texture(id, img.as_raw())?;
        compositor.set_texture_warp(id, warp)?;
        Ok(id)
    }

    pub(crate) fn with_mono(mut self, mono: Option<Eye>) -> Self {
        self.mono = mono;
        self
    }

    /// The textures each eye's image is in: the simulated cameras' targets,
    /// or the coded texture of an eye showing the long link's video.
    pub(crate) fn textures(&self) -> Stereo<TextureId> {
        let targets = self.cameras.textures();
        Stereo::from_fn(|eye| match (self.showing_coded[eye], self.coded[eye]) {
            (true, Some((id, _))) => id,
            _ => targets[eye],
        })
    }

    /// Brings each eye up to `frames`. With `upload`, the robot's pixels go
    /// into the eye's texture too (for a viewer that composites the texture);
    /// without, they are handed back as [`EyeImage::Pixels`].
    pub(crate) fn update<'a>(
        &mut self,
        compositor: &mut Compositor,
        frames: &Stereo<Option<EyeFrame<'a>>>,
        upload: bool,
    ) -> Result<Stereo<EyeImage<'a>>, EyeImageError> {
        let held = self.held;
        let fresh =
            Stereo::from_fn(|eye| frames[eye].is_some_and(|f| held[eye] != Some(f.capture_t_s)));
        let simulate = Eye::BOTH
            .iter()
            .any(|&eye| fresh[eye] && frames[eye].is_some_and(|f| f.pixels.is_none()));
        if simulate {
            let content =
                frames.map(|_, f| f.map(|f| f.content).unwrap_or_default().to_eye_angles());
            let neck = frames.map(|_, f| f.map(|f| f.neck_content).unwrap_or_default().rotation());
            let eyelid = frames.map(|_, f| f.map_or(0.0, |f| f.eyelid_closed));
            self.cameras
                .render_on(compositor, &neck, &content, &eyelid)
                .map_err(EyeImageError::SimulatedCameras)?;
        }
        let textures = self.cameras.textures();
        let coded = self.update_coded(compositor, frames, &fresh, upload)?;
        for eye in Eye::BOTH {
            let Some(frame) = frames[eye] else { continue };
            // The simulated render drew over every eye's texture: pixels
            // held there go in again.
            // A mono robot's pixels go into its one camera's texture only
            // (the other is that camera's size, and not drawn).
            let own = self.mono.is_none_or(|m| m == eye);
            if let (true, true, true, Some(img), None) = (
                upload,
                own,
                fresh[eye] || simulate,
                frame.pixels,
                frame.warp,
            ) {
                compositor
                    .update_texture(textures[eye], img.as_raw())
                    .map_err(EyeImageError::Upload)?;
            }
            if fresh[eye] {
                self.held[eye] = Some(frame.capture_t_s);
            }
        }
        Ok(Stereo::from_fn(|eye| match frames[eye] {
            None => EyeImage::Nothing,
            Some(_) if !fresh[eye] => EyeImage::Unchanged,
            Some(_) if coded[eye].is_some() => {
                EyeImage::Texture(coded[eye].unwrap_or(textures[eye]))
            }
            Some(EyeFrame {
                pixels: Some(img), ..
            }) if !upload => EyeImage::Pixels(img),
            Some(_) => EyeImage::Texture(textures[self.mono.unwrap_or(eye)]),
        }))
    }
}

/// A HUD text line and its colour.
pub(crate) type HudLine = (String, [u8; 3]);

const WHITE: [u8; 3] = [235, 235, 235];
const AMBER: [u8; 3] = [255, 200, 80];
const BLUE: [u8; 3] = [160, 200, 255];
/// A link line longer than this is cut (the panel's width).
const LINK_CHARS: usize = 56;

/// The HUD's text lines: the common ones (each eye's state) first, then
/// what the viewer adds, in the order it adds them.
pub(crate) struct HudLines(Vec<HudLine>);

impl HudLines {
    pub(crate) fn new(states: &Stereo<EyeHudState>, input: &HudInput<'_>) -> Self {
        Self(common_lines(states, input))
    }

    /// The control loop's and the display's rates.
    pub(crate) fn rates(mut self, control_hz: f64, display_hz: f64) -> Self {
        self.0.push((
            format!("control {control_hz:5.1} Hz  display {display_hz:5.1} Hz"),
            WHITE,
        ));
        self
    }

    /// The shown frame's age (`None` before the first), and the mouse's
    /// fixation distance where there is one.
    pub(crate) fn frame_age(mut self, frame_age_s: Option<f64>, fixation_m: Option<f64>) -> Self {
        let line = match (frame_age_s, fixation_m) {
            (None, _) => "no camera frame yet".to_owned(),
            (Some(age_s), None) => format!("frame age {:4.0} ms", 1000.0 * age_s),
            (Some(age_s), Some(fixation_m)) => format!(
                "frame age {:4.0} ms  fixation {fixation_m:.2} m",
                1000.0 * age_s
            ),
        };
        self.0.push((line, WHITE));
        self
    }

    /// The operator's head and, from a robot with one, the neck (DESIGN §8).
    pub(crate) fn head(mut self, head: HeadAngles, neck: Option<NeckAngles>) -> Self {
        let mut line = format!(
            "head yaw {:+5.1} pitch {:+5.1} roll {:+5.1}",
            head.yaw_deg, head.pitch_deg, head.roll_deg
        );
        if let Some(n) = neck {
            line.push_str(&format!(
                "  neck yaw {:+5.1} pitch {:+5.1} roll {:+5.1}",
                n.yaw_deg, n.pitch_deg, n.roll_deg
            ));
        }
        self.0.push((line, WHITE));
        self
    }

    /// The robot's face as the last tick drove it (DESIGN §9): how closed
    /// the eyelid is asked to be, and the brows and mouth shown; nothing
    /// where this end drives no face.
    pub(crate) fn face(mut self, face: Option<&crate::face::FaceRecord>, paused: bool) -> Self {
        let Some(face) = face else { return self };
        let mut line = format!("face  eyelid {:3.0}% closed", 100.0 * face.eyelid_closed);
        if let Some([left_brow, right_brow, mouth]) = &face.expression {
            line.push_str(&format!("  brows {left_brow}/{right_brow}  mouth {mouth}"));
        }
        if paused {
            line.push_str("  (paused)");
        }
        self.0.push((line, WHITE));
        self
    }

    /// The robot link in a few words.
    pub(crate) fn link(mut self, link: &str) -> Self {
        self.0
            .push((link.chars().take(LINK_CHARS).collect(), WHITE));
        self
    }

    /// With the controller elsewhere: whether the gaze link is up.
    pub(crate) fn remote_controller(mut self, gaze_link_up: Option<bool>) -> Self {
        if let Some(up) = gaze_link_up {
            let state = if up { "up" } else { "down" };
            self.0
                .push((format!("controller remote, gaze link {state}"), WHITE));
        }
        self
    }

    /// A warning line (pause, recording, errors), empty when there is none.
    pub(crate) fn flags(mut self, flags: String) -> Self {
        self.0.push((flags, AMBER));
        self
    }

    /// The key legend.
    pub(crate) fn keys(mut self, keys: &[&str]) -> Self {
        self.0.extend(keys.iter().map(|k| ((*k).to_owned(), BLUE)));
        self
    }

    pub(crate) fn into_lines(self) -> Vec<HudLine> {
        self.0
    }
}

/// A rate from the times of its events (frames, ticks), smoothed: the
/// period is averaged exponentially, not its inverse (which jitter biases
/// up). It has no clock: each event's time comes in as `t_s`.
#[derive(Debug, Clone)]
pub(crate) struct RateMeter {
    /// Weight of each new period in the mean, in (0, 1].
    new_weight: f64,
    last_t_s: Option<f64>,
    mean_period_s: f64,
}

impl RateMeter {
    /// `new_weight`: how much each new period moves the mean (0.1: about
    /// the last ten periods count).
    pub(crate) fn new(new_weight: f64) -> Self {
        Self {
            new_weight,
            last_t_s: None,
            mean_period_s: 0.0,
        }
    }

    /// An event at `t_s`; periods that are not positive are ignored.
    pub(crate) fn tick(&mut self, t_s: f64) {
        if let Some(last) = self.last_t_s {
            let dt = t_s - last;
            if dt > 0.0 {
                self.mean_period_s = if self.mean_period_s == 0.0 {
                    dt
                } else {
                    (1.0 - self.new_weight) * self.mean_period_s + self.new_weight * dt
                };
            }
        }
        self.last_t_s = Some(t_s);
    }

    /// Events per second; 0 before the second event.
    pub(crate) fn hz(&self) -> f64 {
        if self.mean_period_s > 0.0 {
            1.0 / self.mean_period_s
        } else {
            0.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_face_line_says_the_eyelid_and_the_expressions_or_nothing() {
        let lines = |face: Option<&crate::face::FaceRecord>, paused: bool| {
            HudLines(Vec::new()).face(face, paused).into_lines()
        };
        assert!(lines(None, false).is_empty());
        let face = crate::face::FaceRecord {
            eyelid_closed: 0.354,
            expression: Some(["sur".into(), "sur".into(), "hap".into()]),
            ..Default::default()
        };
        assert_eq!(
            lines(Some(&face), true)[0].0,
            "face  eyelid  35% closed  brows sur/sur  mouth hap  (paused)"
        );
        let eyelid_only = crate::face::FaceRecord {
            eyelid_closed: 1.0,
            ..Default::default()
        };
        assert_eq!(
            lines(Some(&eyelid_only), false)[0].0,
            "face  eyelid 100% closed"
        );
    }

    #[test]
    fn rate_meter_is_zero_before_two_events() {
        let mut meter = RateMeter::new(0.1);
        assert_eq!(meter.hz(), 0.0);
        meter.tick(1.0);
        assert_eq!(meter.hz(), 0.0);
        meter.tick(1.0); // no time passed: ignored
        assert_eq!(meter.hz(), 0.0);
    }

    #[test]
    fn rate_meter_matches_the_mean_period_written_out() {
        // Periods 10, 20, 10, 40 ms; weight 0.25.
        let times = [0.0, 0.01, 0.03, 0.04, 0.08];
        let mut meter = RateMeter::new(0.25);
        for t in times {
            meter.tick(t);
        }
        let (d1, d2, d3, d4) = (0.01, 0.03 - 0.01, 0.04 - 0.03, 0.08 - 0.04);
        let m = d1;
        let m = 0.75 * m + 0.25 * d2;
        let m = 0.75 * m + 0.25 * d3;
        let m = 0.75 * m + 0.25 * d4;
        assert!(
            (meter.hz() - 1.0 / m).abs() < 1e-9,
            "{} vs {}",
            meter.hz(),
            1.0 / m
        );
        // A steady 90 Hz reads 90 Hz whatever the weight.
        let mut steady = RateMeter::new(0.05);
        for i in 0..50 {
            steady.tick(f64::from(i) / 90.0);
        }
        assert!((steady.hz() - 90.0).abs() < 1e-6);
    }

    #[test]
    fn rate_meter_ignores_time_going_back() {
        let mut meter = RateMeter::new(0.5);
        meter.tick(0.0);
        meter.tick(0.5);
        meter.tick(0.4);
        assert!((meter.hz() - 2.0).abs() < 1e-12);
    }

    fn lines(build: impl FnOnce(HudLines) -> HudLines) -> Vec<HudLine> {
        let input = HudInput {
            measured: JointAngles::default(),
            out: None,
            release_remaining_s: Stereo::new(None, None),
            head_from_neck: glam::DQuat::IDENTITY,
            local_from_head: glam::DQuat::IDENTITY,
        };
        let common = common_lines(&input.states(), &input).len();
        let all = build(HudLines::new(&input.states(), &input)).into_lines();
        all[common..].to_vec()
    }

    #[test]
    fn hud_lines_read_as_each_viewer_showed_them() {
        let preview = lines(|l| {
            l.rates(99.04, 60.0)
                .frame_age(Some(0.0421), Some(1.5))
                .link("simulated head")
                .flags("PAUSED  ".into())
                .keys(&["a", "b"])
        });
        let text: Vec<&str> = preview.iter().map(|(s, _)| s.as_str()).collect();
        assert_eq!(
            text,
            [
                "control  99.0 Hz  display  60.0 Hz",
                "frame age   42 ms  fixation 1.50 m",
                "simulated head",
                "PAUSED  ",
                "a",
                "b"
            ]
        );
        assert_eq!(preview[3].1, [255, 200, 80]);
        assert_eq!(preview[4].1, [160, 200, 255]);
        let headset = lines(|l| {
            l.frame_age(None, None)
                .link(&"x".repeat(80))
                .remote_controller(Some(false))
        });
        assert_eq!(headset[0].0, "no camera frame yet");
        assert_eq!(headset[1].0, "x".repeat(56));
        assert_eq!(headset[2].0, "controller remote, gaze link down");
        assert_eq!(
            lines(|l| l.frame_age(Some(0.0071), None))[0].0,
            "frame age    7 ms"
        );
        assert!(lines(|l| l.remote_controller(None)).is_empty());
    }
}
