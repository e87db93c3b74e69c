//! Labels and image overlays that other modules write to YARP ports (the
//! carried weight, a map), drawn head-locked over the cameras by the
//! preview and the headset (`overlays` in the config).
//!
//! [`OverlayFeed`] holds the newest message of each, shared with the
//! ports' threads ([`ports`]); [`Overlays`] is a viewer's view of it: each
//! frame it says which overlays show (switched on over RPC, a message
//! received, not older than the timeout) and keeps each one's image,
//! drawn anew only when a new message came.

pub mod ports;

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use glam::{DAffine3, DVec2, DVec3};
use image::RgbaImage;

use crate::config::{Config, OverlaysConfig};
use gazexr_render::hud::pixels::label_image;

/// The newest message of one overlay.
#[derive(Debug, Clone)]
struct Newest<T> {
    value: T,
    at: Instant,
    /// Counts messages across the feed: an image is redrawn when it moved.
    seq: u64,
}

/// The newest text of each label and image of each image overlay.
#[derive(Debug, Default)]
pub struct OverlayFeed {
    labels: Vec<Option<Newest<String>>>,
    images: Vec<Option<Newest<Arc<RgbaImage>>>>,
    seq: u64,
}

pub type SharedFeed = Arc<Mutex<OverlayFeed>>;

/// Locks `feed` even if a port's thread panicked while holding it.
pub fn lock(feed: &Mutex<OverlayFeed>) -> MutexGuard<'_, OverlayFeed> {
    feed.lock().unwrap_or_else(|p| p.into_inner())
}

impl OverlayFeed {
    pub fn new(config: &OverlaysConfig) -> Self {
        Self {
            labels: vec![None; config.labels.len()],
            images: vec![None; config.images.len()],
            seq: 0,
        }
    }

    pub fn shared(self) -> SharedFeed {
        Arc::new(Mutex::new(self))
    }

    /// Label `index` now reads `text` (received `at`); an index out of
    /// range is ignored.
    pub fn set_label(&mut self, index: usize, text: String, at: Instant) {
        self.seq += 1;
        if let Some(slot) = self.labels.get_mut(index) {
            *slot = Some(Newest {
                value: text,
                at,
                seq: self.seq,
            });
        }
    }

    pub fn set_image(&mut self, index: usize, image: RgbaImage, at: Instant) {
        self.seq += 1;
        if let Some(slot) = self.images.get_mut(index) {
            *slot = Some(Newest {
                value: Arc::new(image),
                at,
                seq: self.seq,
            });
        }
    }
}

/// One overlay as the viewer draws it: a label or an image overlay.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OverlayKind {
    Label,
    Image,
}

/// One overlay shown this frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shown {
    /// Into [`Overlays::image`] and friends: labels first, then images.
    pub index: usize,
    /// The message its image shows: a drawer uploads it when this moved
    /// past the one it uploaded last.
    pub seq: u64,
}

/// What one overlay draws: its config and its image now.
#[derive(Debug, Clone)]
struct Drawn {
    kind: OverlayKind,
    /// Into the config's list of its kind.
    config_index: usize,
    timeout: Option<Duration>,
    headset_from_layer: DAffine3,
    size_m: DVec2,
    texture_px: (u32, u32),
    /// The message it shows (0: none yet) and its image.
    seq: u64,
    image: Arc<RgbaImage>,
}

/// A viewer's overlays: which show, and their images.
#[derive(Debug, Clone)]
pub struct Overlays {
    config: OverlaysConfig,
    feed: SharedFeed,
    drawn: Vec<Drawn>,
}

impl Overlays {
    pub fn new(config: &Config, feed: SharedFeed) -> Self {
        let o = &config.overlays;
        let pose = |p: [f64; 3]| DAffine3::from_translation(DVec3::from_array(p));
        let timeout = |t: Option<f64>| t.map(Duration::from_secs_f64);
        let labels = o.labels.iter().enumerate().map(|(i, l)| Drawn {
            kind: OverlayKind::Label,
            config_index: i,
            timeout: timeout(l.timeout_s),
            headset_from_layer: pose(l.position_m),
            size_m: DVec2::from_array(l.size_m),
            texture_px: l.texture_px(),
            seq: 0,
            image: Arc::new(RgbaImage::new(1, 1)),
        });
        let images = o.images.iter().enumerate().map(|(i, g)| Drawn {
            kind: OverlayKind::Image,
            config_index: i,
            timeout: timeout(g.timeout_s),
            headset_from_layer: pose(g.position_m),
            size_m: DVec2::from_array(g.size_m),
            texture_px: (g.width_px, g.height_px),
            seq: 0,
            image: Arc::new(RgbaImage::new(1, 1)),
        });
        Self {
            config: o.clone(),
            feed,
            drawn: labels.chain(images).collect(),
        }
    }

    /// Labels and image overlays together.
    pub fn len(&self) -> usize {
        self.drawn.len()
    }

    pub fn is_empty(&self) -> bool {
        self.drawn.is_empty()
    }

    /// Overlay `index`'s texture size (the same for every message).
    pub fn texture_px(&self, index: usize) -> (u32, u32) {
        self.drawn[index].texture_px
    }

    /// Its pose in the headset frame (head-locked) and size.
    pub fn placement(&self, index: usize) -> (DAffine3, DVec2) {
        let d = &self.drawn[index];
        (d.headset_from_layer, d.size_m)
    }

    /// Its image, `texture_px` large, from the newest message shown.
    pub fn image(&self, index: usize) -> &RgbaImage {
        &self.drawn[index].image
    }

    /// A name for logs and layer records: `label-0`, `image-1`.
    pub fn name(&self, index: usize) -> String {
        let d = &self.drawn[index];
        match d.kind {
            OverlayKind::Label => format!("label-{}", d.config_index),
            OverlayKind::Image => format!("image-{}", d.config_index),
        }
    }

    /// The overlays that show at `now`: switched on (`labels_enabled`,
    /// `images_enabled`: the lab's, by config index), with a message no
    /// older than the timeout. Their images are brought up to date.
    pub fn update(
        &mut self,
        now: Instant,
        labels_enabled: &[bool],
        images_enabled: &[bool],
    ) -> Vec<Shown> {
        let feed = lock(&self.feed);
        let mut shown = Vec::new();
        for (index, d) in self.drawn.iter_mut().enumerate() {
            let (enabled, newest) = match d.kind {
                OverlayKind::Label => (
                    labels_enabled.get(d.config_index),
                    feed.labels[d.config_index]
                        .as_ref()
                        .map(|n| (n.at, n.seq, None, Some(&n.value))),
                ),
                OverlayKind::Image => (
                    images_enabled.get(d.config_index),
                    feed.images[d.config_index]
                        .as_ref()
                        .map(|n| (n.at, n.seq, Some(n.value.clone()), None)),
                ),
            };
            let Some((at, seq, image, text)) = newest else {
                continue;
            };
            let fresh = d
                .timeout
                .is_none_or(|t| now.saturating_duration_since(at) <= t);
            if enabled != Some(&true) || !fresh {
                continue;
            }
            if seq != d.seq {
                d.seq = seq;
                d.image = match (image, text) {
                    (Some(image), _) => image,
                    (None, Some(text)) => {
                        let l = &self.config.labels[d.config_index];
                        Arc::new(label_image(
                            text,
                            d.texture_px,
                            l.text_rgb,
                            l.background_rgba,
                        ))
                    }
                    (None, None) => continue,
                };
            }
            shown.push(Shown { index, seq });
        }
        shown
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> Config {
        Config::from_json_str(
            r#"{"overlays": {
                "labels": [{"port": "/t/weight:i", "timeout_s": 0.5, "text_rgb": [255, 255, 0]},
                           {"port": "/t/note:i", "timeout_s": null, "enabled": false}],
                "images": [{"port": "/t/map:i", "width_px": 4, "height_px": 2}]
            }}"#,
        )
        .unwrap()
    }

    #[test]
    fn a_label_shows_while_fresh_and_switched_on() {
        let config = config();
        let feed = OverlayFeed::new(&config.overlays).shared();
        let mut overlays = Overlays::new(&config, feed.clone());
        assert_eq!(overlays.len(), 3);
        assert_eq!(overlays.name(2), "image-0");
        let t0 = Instant::now();
        let on = [true, true];
        // Nothing received: nothing shows.
        assert!(overlays.update(t0, &on, &[true]).is_empty());
        lock(&feed).set_label(0, "12.5 kg".into(), t0);
        lock(&feed).set_label(1, "note".into(), t0);
        let shown = overlays.update(t0 + Duration::from_millis(100), &on, &[true]);
        assert_eq!(shown.iter().map(|s| s.index).collect::<Vec<_>>(), [0, 1]);
        assert_eq!(overlays.image(0).dimensions(), overlays.texture_px(0));
        // The same message again: the same image.
        let again = overlays.update(t0 + Duration::from_millis(200), &on, &[true]);
        assert_eq!(again, shown);
        // Past its 0.5 s timeout the first goes; the second has none.
        let late = overlays.update(t0 + Duration::from_millis(600), &on, &[true]);
        assert_eq!(late.iter().map(|s| s.index).collect::<Vec<_>>(), [1]);
        // Switched off over RPC: gone, whatever arrives.
        lock(&feed).set_label(0, "13 kg".into(), t0 + Duration::from_millis(700));
        let off = overlays.update(t0 + Duration::from_millis(800), &[false, true], &[true]);
        assert_eq!(off.iter().map(|s| s.index).collect::<Vec<_>>(), [1]);
    }

    #[test]
    fn an_image_overlay_shows_the_image_received() {
        let config = config();
        let feed = OverlayFeed::new(&config.overlays).shared();
        let mut overlays = Overlays::new(&config, feed.clone());
        let t0 = Instant::now();
        let img = RgbaImage::from_pixel(4, 2, image::Rgba([1, 2, 3, 255]));
        lock(&feed).set_image(0, img.clone(), t0);
        let shown = overlays.update(t0, &[false, false], &[true]);
        assert_eq!(shown.iter().map(|s| s.index).collect::<Vec<_>>(), [2]);
        assert_eq!(overlays.image(2), &img);
        // Its 2 s default timeout.
        assert!(overlays
            .update(t0 + Duration::from_millis(2100), &[false, false], &[true])
            .is_empty());
    }
}
