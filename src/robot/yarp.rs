//! The real robot over YARP: [`Robot`] on top of `gazexr_yarp`'s eye link
//! (controlboard) and camera clients.
//!
//! Clocks: the robot stamps encoders and frames on its own clock; the
//! caller works on its own. We map one onto the other with the smallest
//! observed `arrival − stamp` (the link's fastest delivery), so capture
//! times keep their true spacing and a late frame keeps its lateness.
//!
//! A lost link is not an error for the caller: reads give no reading and
//! commands are dropped (the link zeroes what it still can) while it
//! reconnects with back-off; the state is in [`YarpRobot::link_state`].

use std::net::IpAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::config::{Config, ImageTransport, RobotConfig};
use gazexr_core::clock::ClockMap;
use gazexr_core::{Eye, JointAngles, JointLimits, JointVelocities};
use gazexr_sync::error_chain;
use gazexr_yarp::camera::{CameraClient, Frame, Pixels, Transport};
use gazexr_yarp::controlboard::{ControlBoardConfig, EyeLink, LinkState, EYE_JOINTS};
use gazexr_yarp::name::NameServer;
use gazexr_yarp::YarpError;

use super::{
    CameraFrame, EncoderReading, LinkReport, NeckAngles, NeckLimits, NeckVelocities, Robot,
    RobotError,
};

impl YarpRobotParams {
    /// The long link's video undone on the CPU: for a viewer whose quads
    /// take pixels straight (the headset), not the compositor's textures.
    pub fn unwarp_video_on_cpu(&mut self) {
        if let Some(v) = &mut self.video {
            v.unwarp_on_cpu = true;
        }
    }
}

/// Which camera ports to read.
#[derive(Debug, Clone, PartialEq)]
pub enum CameraPorts {
    /// One port per eye.
    Separate { left: String, right: String },
    /// One side-by-side stereo port (left half, right half).
    SideBySide(String),
    /// One camera only (`cameras.mono`): its eye and port.
    Mono(Eye, String),
    /// No cameras (a controller next to the robot needs none).
    None,
}

/// Everything needed to join a robot's YARP network.
#[derive(Debug, Clone)]
pub struct YarpRobotParams {
    /// `None`: as YARP's tools find it (`yarp.conf`).
    pub(crate) name_server: Option<(String, u16)>,
    pub(crate) head: ControlBoardConfig,
    pub(crate) cameras: CameraPorts,
    pub(crate) transport: Transport,
    /// Prefix of the ports gazexr opens, e.g. `/gazexr`.
    pub local_prefix: String,
    pub(crate) listen_host: IpAddr,
    /// Encoders older than this mean a lost link.
    pub(crate) stale_after: Duration,
    /// The image size the config's camera models have, per eye; frames of
    /// another size are dropped (eq. 2 would size their quads wrongly).
    pub(crate) camera_sizes_px: Option<[(u32, u32); 2]>,
    /// Per neck joint (pitch, roll, yaw), the sign that turns the robot's
    /// angle into gazexr's (DESIGN §8).
    pub(crate) neck_signs: [f64; 3],
    /// A viewer's cameras from `gazexr robot`'s video link (`link.video`
    /// `h264`) instead of the camera ports.
    pub(crate) video: Option<VideoParams>,
}

/// Where a viewer takes the long link's video from.
#[derive(Debug, Clone)]
pub(crate) struct VideoParams {
    pub(crate) config: Box<crate::config::Config>,
    /// Undo the gaze warp on the CPU (a viewer that shows pixels without
    /// the compositor: the headset) rather than in the compositor.
    pub(crate) unwarp_on_cpu: bool,
}

/// What this process is on the robot's YARP network.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum YarpRole {
    /// Viewer and controller in one process: cameras, encoders, commands.
    Alone,
    /// `gazexr robot`, next to the robot: encoders and commands, no cameras.
    Controller,
    /// A viewer whose controller runs elsewhere: cameras and encoders;
    /// it never changes a control mode nor commands.
    Viewer,
}

impl YarpRole {
    /// Appended to `robot.local_prefix`, so that a controller and a viewer
    /// on one network open differently named ports.
    pub(crate) fn prefix_suffix(self) -> &'static str {
        match self {
            YarpRole::Alone => "",
            YarpRole::Controller => "/robot",
            YarpRole::Viewer => "/viewer",
        }
    }
}

/// How near home the eyes must get (the encoders' noise is far below it).
const HOME_TOLERANCE_DEG: f64 = 0.5;

impl YarpRobotParams {
    /// From the config's `robot` section (already validated).
    pub fn from_config(r: &RobotConfig) -> Result<Self, RobotError> {
        let listen_host: IpAddr = r
            .listen_host
            .parse()
            .map_err(|_| RobotError::Other(format!("robot.listen_host {:?}", r.listen_host)))?;
        let cameras = match &r.cameras.stereo {
            Some(s) => CameraPorts::SideBySide(s.clone()),
            None => CameraPorts::Separate {
                left: r.cameras.left.clone(),
                right: r.cameras.right.clone(),
            },
        };
        Ok(YarpRobotParams {
            name_server: r.name_server.as_ref().map(|n| (n.host.clone(), n.port)),
            head: ControlBoardConfig {
                remote: r.head.clone(),
                local: format!("{}/head", r.local_prefix),
                joint_names: [
                    r.joints.tilt.clone(),
                    r.joints.version.clone(),
                    r.joints.vergence.clone(),
                ],
                neck_names: None,
                listen_host,
                timeout: HEAD_TIMEOUT,
                observe_only: false,
                modes_file: gazexr_yarp::modes_record::default_path(&r.head),
                home: r
                    .home_deg
                    .map(|target_deg| gazexr_yarp::controlboard::Homing {
                        target_deg,
                        speed_deg_s: r.home_speed_deg_s,
                        timeout: Duration::from_secs_f64(r.home_timeout_s),
                        tolerance_deg: HOME_TOLERANCE_DEG,
                    }),
            },
            cameras,
            transport: match r.transport {
                ImageTransport::Tcp => Transport::Tcp,
                ImageTransport::Mjpeg => Transport::Mjpeg,
            },
            local_prefix: r.local_prefix.clone(),
            listen_host,
            stale_after: Duration::from_secs_f64(r.stale_after_s),
            camera_sizes_px: None,
            neck_signs: r.neck_joints.axes().map(|(_, sign)| sign),
            video: None,
        })
    }

    /// For `role`, from the whole config (the robot section, and the camera
    /// models that the images must match).
    pub fn for_role(config: &Config, role: YarpRole) -> Result<Self, RobotError> {
        let mut p = Self::from_config(&config.robot)?;
        p.local_prefix = format!("{}{}", p.local_prefix, role.prefix_suffix());
        p.head.local = format!("{}/head", p.local_prefix);
        p.head.observe_only = role == YarpRole::Viewer;
        let video = config.link.video == crate::config::VideoPath::H264;
        // `gazexr robot` reads the cameras only to code them for the link;
        // a viewer then takes them from it.
        if (role == YarpRole::Controller && !video) || (role == YarpRole::Viewer && video) {
            p.cameras = CameraPorts::None;
        } else if let (Some(eye), CameraPorts::Separate { left, right }) =
            (config.cameras.mono, &p.cameras)
        {
            // The other camera is not opened: it may not work at all.
            let port = if eye == Eye::Left { left } else { right };
            p.cameras = CameraPorts::Mono(eye, port.clone());
        }
        if role == YarpRole::Viewer && video {
            p.video = Some(VideoParams {
                config: Box::new(config.clone()),
                unwarp_on_cpu: false,
            });
        }
        let size = |c: &crate::config::CameraConfig| (c.width_px, c.height_px);
        p.camera_sizes_px = Some([size(&config.cameras.left), size(&config.cameras.right)]);
        // The neck is driven (and read) where it follows the head.
        if config.neck_enabled() {
            p.head.neck_names = Some(config.robot.neck_joints.axes().map(|(name, _)| name));
        }
        Ok(p)
    }
}

/// The name server the config names, or as YARP's own tools find it.
pub fn name_server(configured: &Option<(String, u16)>) -> Result<NameServer, YarpError> {
    match configured {
        Some((host, port)) => Ok(NameServer::new(host.clone(), *port)),
        None => NameServer::from_yarp_config(),
    }
}

/// The name server's address when it is on another machine while our ports
/// listen on loopback only (peers there could not reach them).
fn unreachable_from(ns_host: &str, listen_host: IpAddr) -> Option<String> {
    use gazexr_yarp::name::{resolve_within, RESOLVE_TIMEOUT};
    if !listen_host.is_loopback() {
        return None;
    }
    // Within the resolver's deadline: a hung DNS must not stall start-up.
    let ip = resolve_within(ns_host, 0, RESOLVE_TIMEOUT).ok()?.ip();
    // An address this machine can bind is one of its own.
    let local = ip.is_loopback() || std::net::UdpSocket::bind((ip, 0)).is_ok();
    (!local).then(|| ip.to_string())
}

fn yarp_err(e: YarpError) -> RobotError {
    match e {
        YarpError::Io { .. } | YarpError::NotRegistered(_) | YarpError::NameServer(_) => {
            RobotError::LinkLost(error_chain(&e))
        }
        _ => RobotError::Other(error_chain(&e)),
    }
}

/// The robot's eyes and cameras over YARP.
pub struct YarpRobot {
    eyes: EyeLink,
    cameras: Vec<(Option<Eye>, CameraClient)>,
    clock: ClockMap,
    last_encoder_seq: Option<(i64, f64)>,
    camera_sizes_px: Option<[(u32, u32); 2]>,
    last_command_sent: bool,
    /// Where the caller's clock starts ([`Robot::use_clock`]).
    epoch: Option<Instant>,
    /// Eyes whose wrong image size was already logged.
    size_warned: [bool; 2],
    neck_signs: [f64; 3],
    /// The long link's video, where the cameras come that way.
    video: Option<crate::video::VideoIn>,
}

impl YarpRobot {
    /// Find the name server and the cameras; the head connects on first use
    /// (and again whenever its link is lost).
    pub fn connect(p: &YarpRobotParams) -> Result<Self, RobotError> {
        let ns = name_server(&p.name_server).map_err(yarp_err)?;
        if let Some(remote) = unreachable_from(&ns.host, p.listen_host) {
            log::warn!(
                "the name server is on another machine ({remote}) but gazexr's ports listen on \
                 {}: the robot's ports cannot connect to them; set robot.listen_host to this \
                 machine's address on that network",
                p.listen_host
            );
        }
        let cameras = open_cameras(&ns, p)?;
        let video = match &p.video {
            Some(v) => Some(open_video(&ns, v)?),
            None => None,
        };
        let mut eyes = EyeLink::new(ns, p.head.clone());
        eyes.stale_after = p.stale_after;
        eyes.ensure_up();
        Ok(YarpRobot {
            eyes,
            cameras,
            clock: ClockMap::default(),
            last_encoder_seq: None,
            camera_sizes_px: p.camera_sizes_px,
            last_command_sent: false,
            epoch: None,
            size_warned: [false; 2],
            neck_signs: p.neck_signs,
            video,
        })
    }

    /// The video link's frames, their Unix stamps put on the caller's clock.
    fn video_frames(&self, now_s: f64, out: &mut Vec<CameraFrame>) {
        let Some(video) = &self.video else { return };
        let unix_now_s = crate::gaze::link::unix_now_s();
        // Unix time at the caller's zero.
        let zero_unix_s = match self.epoch {
            Some(epoch) => unix_now_s - epoch.elapsed().as_secs_f64(),
            None => unix_now_s - now_s,
        };
        for mut f in video.take() {
            f.capture_t_s -= zero_unix_s;
            f.arrival_t_s -= zero_unix_s;
            out.push(f);
        }
    }

    pub fn link_state(&self) -> LinkState {
        self.eyes.state()
    }

    /// `at` on the caller's clock: exactly, once the caller said where its
    /// clock starts ([`Robot::use_clock`]); else counted back from `now_s`,
    /// which the caller takes to be `now`.
    fn seconds_at(&self, at: Instant, now_s: f64, now: Instant) -> f64 {
        match self.epoch {
            Some(epoch) => {
                let since = at.saturating_duration_since(epoch).as_secs_f64();
                let before = epoch.saturating_duration_since(at).as_secs_f64();
                since - before
            }
            None => now_s - now.saturating_duration_since(at).as_secs_f64(),
        }
    }

    /// The config's limits intersected with what the robot reports (the
    /// robot's own bounds win where they are tighter).
    pub(crate) fn effective_limits(&self, config: JointLimits) -> JointLimits {
        intersect_limits(config, self.eyes.device_limits)
    }

    /// Whether both halves of a side-by-side frame fit (before splitting).
    fn stereo_fits(&mut self, f: &Frame) -> bool {
        let half = (f.image.width_px / 2, f.image.height_px);
        // Both checked, so that each eye's misfit is reported.
        let left = self.size_fits(Eye::Left, half);
        let right = self.size_fits(Eye::Right, half);
        left && right
    }

    /// Whether a frame of size `got` fits the config's camera model of
    /// `eye` (the camera client refused other sizes from their headers
    /// already, before decoding them). The first misfit per eye is logged.
    fn size_fits(&mut self, eye: Eye, got: (u32, u32)) -> bool {
        let Some(sizes) = self.camera_sizes_px else {
            return true;
        };
        let k = eye as usize;
        if got == sizes[k] {
            return true;
        }
        if !self.size_warned[k] {
            self.size_warned[k] = true;
            log::error!(
                "the {} camera sends {}x{} images but cameras.{}.width_px/height_px say \
                 {}x{}: its frames are dropped; set the camera model in the config",
                eye.name(),
                got.0,
                got.1,
                eye.name(),
                sizes[k].0,
                sizes[k].1
            );
        }
        false
    }

    /// `image` (`f`'s pixels, or one half of them) posed at `f`'s times; its
    /// pixels were made RGBA on the camera's thread.
    fn frame_to_camera(
        &mut self,
        eye: Eye,
        image: Arc<image::RgbaImage>,
        f: &Frame,
        now_s: f64,
        now: Instant,
    ) -> CameraFrame {
        let arrival_t_s = self.seconds_at(f.received, now_s, now);
        let capture_t_s = match f.stamp.and_then(|s| s.time()) {
            Some(t) => self
                .clock
                .to_local(t)
                .unwrap_or(arrival_t_s)
                .min(arrival_t_s),
            None => arrival_t_s,
        };
        CameraFrame {
            eye,
            capture_t_s,
            arrival_t_s,
            angles_at_capture: None,
            neck_at_capture: None,
            eyelid_at_capture: None,
            image: Some(image),
            warp: None,
            posed_by_frame: false,
        }
    }
}

/// The video link to `gazexr robot`: at `link.video_address`, else on the
/// host its gaze port is registered at.
fn open_video(ns: &NameServer, v: &VideoParams) -> Result<crate::video::VideoIn, RobotError> {
    let gaze_host = || Ok(ns.query(&v.config.robot.gaze_port)?.host);
    let addr = crate::video::VideoIn::address(&v.config.link, gaze_host)
        .map_err(|e| RobotError::Other(format!("the video link's address: {e:#}")))?;
    crate::video::VideoIn::open(&v.config, addr, v.unwarp_on_cpu)
        .map_err(|e| RobotError::Other(format!("the video link from {addr}: {e:#}")))
}

/// The camera clients `p` asks for, each bounded by its camera model.
fn open_cameras(
    ns: &NameServer,
    p: &YarpRobotParams,
) -> Result<Vec<(Option<Eye>, CameraClient)>, RobotError> {
    let local = |side: &str| format!("{}/cam/{side}:i", p.local_prefix);
    let open = |remote: &str, side: &str, px: Option<(u32, u32)>| {
        CameraClient::open(ns, remote, &local(side), p.transport, p.listen_host, px)
            .map_err(yarp_err)
    };
    match &p.cameras {
        CameraPorts::Separate { left, right } => {
            [(Eye::Left, left, "left"), (Eye::Right, right, "right")]
                .into_iter()
                .map(|(eye, remote, side)| {
                    let px = p.camera_sizes_px.map(|s| s[eye as usize]);
                    Ok((Some(eye), open(remote, side, px)?))
                })
                .collect()
        }
        CameraPorts::SideBySide(remote) => {
            // Both halves side by side (two camera models of different
            // sizes never fit one frame: `stereo_fits` says so).
            let px = p
                .camera_sizes_px
                .map(|[l, r]| (l.0.max(r.0).saturating_mul(2), l.1.max(r.1)));
            // Split into its halves on the camera's thread.
            let (local, transport, host) = (local("stereo"), p.transport, p.listen_host);
            let cam = CameraClient::open_side_by_side(ns, remote, &local, transport, host, px)
                .map_err(yarp_err)?;
            Ok(vec![(None, cam)])
        }
        CameraPorts::Mono(eye, remote) => {
            let px = p.camera_sizes_px.map(|s| s[*eye as usize]);
            Ok(vec![(Some(*eye), open(remote, eye.name(), px)?)])
        }
        CameraPorts::None => Ok(Vec::new()),
    }
}

impl Robot for YarpRobot {
    fn read_encoders(&mut self, now_s: f64) -> Result<Option<EncoderReading>, RobotError> {
        let Some(r) = self.eyes.read() else {
            return Ok(None);
        };
        let arrival_s = self.seconds_at(r.received, now_s, Instant::now());
        let t_s = match r.stamp.and_then(|s| s.time().map(|t| (s.seq, t))) {
            Some((seq, t)) => {
                // Feed the clock map once per distinct reading.
                if self.last_encoder_seq.map(|(s, _)| s) != Some(seq) {
                    self.last_encoder_seq = Some((seq, t));
                    self.clock.observe(t, arrival_s)
                } else {
                    self.clock.to_local(t).unwrap_or(arrival_s)
                }
            }
            // No stamp time: the arrival is the best we know.
            None => arrival_s,
        };
        let [tilt_deg, version_deg, vergence_deg] = r.angles_deg;
        let sign = self.neck_signs;
        Ok(Some(EncoderReading {
            t_s: t_s.min(now_s),
            angles: JointAngles::new(tilt_deg, version_deg, vergence_deg),
            neck: r.neck_deg.map(|[p, r, y]| NeckAngles {
                pitch_deg: sign[0] * p,
                roll_deg: sign[1] * r,
                yaw_deg: sign[2] * y,
            }),
        }))
    }

    fn has_neck(&self) -> bool {
        self.eyes.drives_neck()
    }

    fn neck_present(&self) -> [bool; 3] {
        self.eyes.neck_present()
    }

    fn send_neck_velocities(&mut self, _now_s: f64, c: NeckVelocities) -> Result<(), RobotError> {
        let v = c.as_array();
        if v.iter().any(|x| !x.is_finite()) {
            return Err(RobotError::Other(format!(
                "refusing a non-finite neck command {v:?}"
            )));
        }
        let sign = self.neck_signs;
        // While the link is down nothing is sent, as for the eyes.
        self.eyes
            .command_neck([sign[0] * v[0], sign[1] * v[1], sign[2] * v[2]]);
        Ok(())
    }

    fn send_velocities(&mut self, _now_s: f64, c: JointVelocities) -> Result<(), RobotError> {
        let v = [c.tilt_deg_s, c.version_deg_s, c.vergence_deg_s];
        if v.iter().any(|x| !x.is_finite()) {
            return Err(RobotError::Other(format!(
                "refusing a non-finite command {v:?}"
            )));
        }
        // While the link is down nothing is sent; the link says why.
        self.last_command_sent = self.eyes.command(v);
        Ok(())
    }

    fn poll_frames(&mut self, now_s: f64) -> Result<Vec<CameraFrame>, RobotError> {
        let now = Instant::now();
        let mut out = Vec::new();
        let mut cams = std::mem::take(&mut self.cameras);
        for (eye, cam) in cams.iter_mut() {
            for f in cam.poll() {
                // The camera's thread made the pixels (and split a stereo
                // frame): they are only passed on here.
                match (*eye, &f.pixels) {
                    (Some(eye), Pixels::Whole(rgba)) => {
                        if self.size_fits(eye, (f.image.width_px, f.image.height_px)) {
                            let rgba = rgba.clone();
                            out.push(self.frame_to_camera(eye, rgba, &f, now_s, now));
                        }
                    }
                    (None, Pixels::SideBySide { left, right }) => {
                        if self.stereo_fits(&f) {
                            for (eye, half) in [(Eye::Left, left), (Eye::Right, right)] {
                                let half = half.clone();
                                out.push(self.frame_to_camera(eye, half, &f, now_s, now));
                            }
                        }
                    }
                    // Each client is opened for one kind (`open_cameras`).
                    _ => log::warn!("dropping a camera frame split otherwise than its port"),
                }
            }
        }
        self.cameras = cams;
        self.video_frames(now_s, &mut out);
        Ok(out)
    }

    fn stop(&mut self, _now_s: f64) -> Result<(), RobotError> {
        self.eyes.shutdown().map_err(yarp_err)
    }

    fn can_home(&self) -> bool {
        self.eyes.can_home()
    }

    fn stop_extra(&self) -> Duration {
        self.eyes.homing_time()
    }

    fn home(&mut self) -> bool {
        if !self.eyes.can_home() {
            return false;
        }
        self.eyes.home_and_say("on request");
        true
    }

    fn limits_within(&self, configured: JointLimits) -> JointLimits {
        self.effective_limits(configured)
    }

    fn neck_limits_within(&self, configured: NeckLimits) -> NeckLimits {
        intersect_neck_limits(configured, self.eyes.neck_device_limits, self.neck_signs)
    }

    fn use_clock(&mut self, epoch: Instant) {
        self.epoch = Some(epoch);
    }

    fn link_status(&self) -> String {
        let role = if self.eyes.observe_only() {
            " (watching)"
        } else {
            ""
        };
        let head = match self.eyes.state() {
            LinkState::Up => format!("YARP head up{role}"),
            LinkState::Down { reason, .. } => format!("YARP head down{role}: {reason}"),
        };
        match &self.video {
            Some(v) => format!("{head}; {}", v.status().line()),
            None => head,
        }
    }

    fn link_report(&self) -> LinkReport {
        LinkReport {
            up: self.eyes.state() == LinkState::Up,
            command_reached: self.last_command_sent,
            connections: self.eyes.connections,
        }
    }

    /// Zero velocities and let go, leaving the control modes as they are.
    fn give_way(&mut self, _now_s: f64) -> Result<(), RobotError> {
        self.eyes.release().map_err(yarp_err)
    }
}

impl Drop for YarpRobot {
    fn drop(&mut self) {
        for (_, cam) in &self.cameras {
            cam.request_stop();
        }
        if let Err(e) = self.eyes.shutdown() {
            log::warn!("leaving the robot: {}", error_chain(&e));
        }
    }
}

/// `config` cut to the device's limits (degrees, per eye joint; `None`
/// where the device reports none). A configured range that misses the
/// device's entirely holds the joint still at the device's nearest bound.
pub(crate) fn intersect_limits(
    config: JointLimits,
    device: [Option<(f64, f64)>; EYE_JOINTS],
) -> JointLimits {
    JointLimits {
        tilt_deg: cut(config.tilt_deg, device[0]),
        version_deg: cut(config.version_deg, device[1]),
        vergence_deg: cut(config.vergence_deg, device[2]),
    }
}

/// One joint's configured range `c` cut to the device's `d`; a range that
/// misses the device's entirely becomes the device's nearest point.
fn cut(c: [f64; 2], d: Option<(f64, f64)>) -> [f64; 2] {
    match d {
        Some((dlo, dhi)) => {
            let (lo, hi) = (c[0].max(dlo), c[1].min(dhi));
            if lo <= hi {
                [lo, hi]
            } else {
                let p = lo.min(dhi).max(dlo);
                [p, p]
            }
        }
        None => c,
    }
}

/// The neck's configured limits cut to the device's, which are in the
/// robot's signs (`signs`: +1, or −1 where gazexr's angle is the robot's
/// negated, so the device's range is mirrored).
pub(crate) fn intersect_neck_limits(
    config: NeckLimits,
    device: [Option<(f64, f64)>; 3],
    signs: [f64; 3],
) -> NeckLimits {
    let ours = |k: usize| {
        device[k].map(
            |(lo, hi)| {
                if signs[k] < 0.0 {
                    (-hi, -lo)
                } else {
                    (lo, hi)
                }
            },
        )
    };
    NeckLimits {
        pitch_deg: cut(config.pitch_deg, ours(0)),
        roll_deg: cut(config.roll_deg, ours(1)),
        yaw_deg: cut(config.yaw_deg, ours(2)),
    }
}

/// Whether port `name` is served now: the name server knows it and it
/// takes connections (a registration left by a crashed process does not
/// count). With `robot.gaze_port`: whether a `gazexr robot` runs.
pub fn port_alive(ns: &NameServer, name: &str) -> bool {
    ns.query(name)
        .ok()
        .and_then(|c| c.socket_addr().ok())
        .is_some_and(|addr| {
            std::net::TcpStream::connect_timeout(&addr, Duration::from_millis(500)).is_ok()
        })
}

/// How long [`YarpRobot`] waits for each RPC of the head.
pub(crate) const HEAD_TIMEOUT: Duration = Duration::from_secs(2);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Config, ConfigError};

    #[test]
    fn params_come_from_the_config_robot_section() {
        let c = Config::from_json_str(
            r#"{"robot": {"kind": "yarp", "head": "/icub3/head",
                "joints": {"tilt": "eyes_tilt", "version": "eyes_vers", "vergence": "none"},
                "cameras": {"left": "/a", "right": "/b", "stereo": "/icub3/cam/stereo"},
                "transport": "mjpeg", "name_server": {"host": "10.0.0.2", "port": 10000}}}"#,
        )
        .unwrap();
        let p = YarpRobotParams::from_config(&c.robot).unwrap();
        assert_eq!(p.head.remote, "/icub3/head");
        assert_eq!(p.head.local, "/gazexr/head");
        assert_eq!(p.head.joint_names[2], "none");
        assert_eq!(
            p.cameras,
            CameraPorts::SideBySide("/icub3/cam/stereo".into())
        );
        assert_eq!(p.transport, Transport::Mjpeg);
        assert_eq!(p.name_server, Some(("10.0.0.2".into(), 10000)));
        assert_eq!(p.stale_after, Duration::from_millis(500));
    }

    #[test]
    fn bad_robot_fields_are_named() {
        for (json, field) in [
            (r#"{"robot": {"head": "icub/head"}}"#, "robot.head"),
            (
                r#"{"robot": {"listen_host": "localhost"}}"#,
                "robot.listen_host",
            ),
            (
                r#"{"robot": {"joints": {"tilt": ""}}}"#,
                "robot.joints.tilt",
            ),
            (r#"{"robot": {"stale_after_s": 0}}"#, "robot.stale_after_s"),
            (r#"{"robot": {"kind": "real"}}"#, "robot.kind"),
        ] {
            match Config::from_json_str(json) {
                Err(ConfigError::Field { field: f, .. }) => assert_eq!(f, field, "{json}"),
                other => panic!("{json}: {other:?}"),
            }
        }
    }

    #[test]
    fn a_loopback_listener_is_flagged_only_for_a_name_server_elsewhere() {
        let lo: IpAddr = "127.0.0.1".parse().unwrap();
        assert_eq!(unreachable_from("127.0.0.1", lo), None);
        assert_eq!(unreachable_from("localhost", lo), None);
        // TEST-NET-3 is nobody's own address.
        assert_eq!(
            unreachable_from("203.0.113.7", lo).as_deref(),
            Some("203.0.113.7")
        );
        let any: IpAddr = "0.0.0.0".parse().unwrap();
        assert_eq!(unreachable_from("203.0.113.7", any), None);
    }

    #[test]
    fn the_neck_s_device_limits_cut_in_gazexr_s_signs() {
        let config = gazexr_core::NeckLimits::default(); // pitch ±30, roll ±20, yaw ±45
        let device = [Some((-10.0, 40.0)), None, Some((-50.0, 30.0))];
        // Yaw's sign is flipped: the device's [−50, 30] is gazexr's [−30, 50].
        let cut = intersect_neck_limits(config, device, [1.0, 1.0, -1.0]);
        assert_eq!(cut.pitch_deg, [-10.0, 30.0]);
        assert_eq!(cut.roll_deg, [-20.0, 20.0]);
        assert_eq!(cut.yaw_deg, [-30.0, 45.0]);
    }

    #[test]
    fn device_limits_cut_the_configured_ones_and_never_widen_them() {
        let config = JointLimits {
            tilt_deg: [-20.0, 20.0],
            version_deg: [30.0, 40.0],
            vergence_deg: [-5.0, -1.0],
        };
        let cut = intersect_limits(
            config,
            [Some((-10.0, 25.0)), Some((-25.0, 25.0)), Some((0.0, 10.0))],
        );
        assert_eq!(cut.tilt_deg, [-10.0, 20.0]);
        // Disjoint ranges: still at the device's bound nearest the config.
        assert_eq!(cut.version_deg, [25.0, 25.0]);
        assert_eq!(cut.vergence_deg, [0.0, 0.0]);
        assert_eq!(intersect_limits(config, [None; EYE_JOINTS]), config);
    }
}
