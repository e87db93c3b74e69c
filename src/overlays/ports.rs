//! The overlays' input ports: one per label (a Bottle of text, as
//! `yarp write` sends) and one per image overlay (`yarp::sig::Image`),
//! each read on a thread of its own into the [`super::OverlayFeed`].
//! Opened where the viewer finds a name server, as its RPC port is.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use gazexr_sync::{error_chain, Throttle};
use gazexr_yarp::bottle::{self, Value};
use gazexr_yarp::port::{InputPort, Received};
use gazexr_yarp::Limits;

use super::{lock, SharedFeed};
use crate::config::{Config, LabelConfig};

/// The largest label message: text, not documents.
const MAX_LABEL_BYTES: usize = 64 << 10;
/// How often a port's thread looks whether it must end.
const POLL: Duration = Duration::from_millis(100);

/// The open ports; dropping them ends their threads and gives back the names.
pub struct OverlayPorts {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl Drop for OverlayPorts {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// What one port carries, and which overlay (labels first, then images) it feeds.
#[derive(Clone)]
enum Carries {
    /// Text, drawn here as the label's config says.
    Label(usize, Box<LabelConfig>),
    Image(usize),
}

/// Opens every configured overlay's port, or none (logged once, naming
/// why) where there is no name server; `None` too where none is configured.
pub fn open(config: &Config, feed: &SharedFeed) -> Option<OverlayPorts> {
    let o = &config.overlays;
    if o.labels.is_empty() && o.images.is_empty() {
        return None;
    }
    let (ns, host) = match crate::lab::port::viewer_network(config) {
        Ok(found) => found,
        Err(why) => {
            log::warn!("no labels or image overlays ({why}): they are fed by YARP ports");
            return None;
        }
    };
    let stop = Arc::new(AtomicBool::new(false));
    let mut threads = Vec::new();
    let label_limits = Limits {
        max_message_bytes: MAX_LABEL_BYTES.min(ns.limits.max_message_bytes),
        max_queued_bytes: 4 * MAX_LABEL_BYTES,
        ..ns.limits
    };
    let ports = o
        .labels
        .iter()
        .enumerate()
        .map(|(i, l)| {
            let carries = Carries::Label(i, Box::new(l.clone()));
            (&l.port, carries, label_limits)
        })
        .chain(o.images.iter().enumerate().map(|(i, g)| {
            let limits = ns.limits.for_camera((g.width_px, g.height_px), 2);
            (&g.port, Carries::Image(o.labels.len() + i), limits)
        }));
    for (name, carries, limits) in ports {
        if let Err(why) = crate::lab::port::refuse_if_taken(&ns, name) {
            log::warn!("overlay not shown: {why}");
            continue;
        }
        // Writers send when the value changes: no first-message deadline.
        let port = match InputPort::open_patient(&ns, name, host, limits) {
            Ok(port) => port,
            Err(e) => {
                log::warn!("overlay {name} not shown: {}", error_chain(&e));
                continue;
            }
        };
        log::info!("overlay: {name} takes {}", what(&carries));
        let (feed, stop) = (feed.clone(), stop.clone());
        let spawned = std::thread::Builder::new()
            .name(format!("overlay {name}"))
            .spawn(move || read(&port, carries, limits, &feed, &stop));
        match spawned {
            Ok(t) => threads.push(t),
            Err(e) => log::warn!("overlay {name} not shown: cannot start its thread: {e}"),
        }
    }
    Some(OverlayPorts { stop, threads })
}

fn what(carries: &Carries) -> &'static str {
    match carries {
        Carries::Label(..) => "text (`yarp write`)",
        Carries::Image(_) => "images",
    }
}

fn read(port: &InputPort, carries: Carries, limits: Limits, feed: &SharedFeed, stop: &AtomicBool) {
    let bad = Throttle::new();
    while !stop.load(Ordering::SeqCst) {
        let Some(first) = port.recv_timeout(POLL) else {
            continue;
        };
        // Only the newest counts: the rest are not decoded.
        let m = port.drain().pop().unwrap_or(first);
        if let Err(why) = take(&m, &carries, &limits, feed) {
            if let Some(n) = bad.note() {
                log::warn!("{}: dropped a message ({n} so far): {why}", port.name());
            }
        }
    }
}

/// Decodes (and for a label draws) one message into the feed; the
/// drawing happens here, not on a viewer's frame.
fn take(m: &Received, carries: &Carries, limits: &Limits, feed: &SharedFeed) -> Result<(), String> {
    match carries {
        Carries::Label(i, label) => {
            let (items, _) = bottle::decode(&m.payload, limits).map_err(|e| error_chain(&e))?;
            let image = super::draw_label(label, &label_text(&items));
            lock(feed).set(*i, image, m.received);
        }
        Carries::Image(i) => {
            let img =
                gazexr_yarp::image::decode(&m.payload, limits).map_err(|e| error_chain(&e))?;
            let rgba = img.to_rgba().map_err(|e| error_chain(&e))?;
            lock(feed).set(*i, rgba, m.received);
        }
    }
    Ok(())
}

/// A label's text: its strings as written, other items in YARP's text form.
pub(crate) fn label_text(items: &[Value]) -> String {
    items
        .iter()
        .map(|v| match v {
            Value::String(s) => s.clone(),
            other => bottle::to_text(std::slice::from_ref(other)),
        })
        .collect::<Vec<_>>()
        .join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_label_reads_as_it_was_written() {
        // `yarp write` turns `weight 12.5 kg` into a string, a float, a string.
        let items = [Value::str("weight"), Value::Float64(12.5), Value::str("kg")];
        assert_eq!(label_text(&items), "weight 12.5 kg");
        assert_eq!(label_text(&[Value::Int32(3)]), "3");
        assert_eq!(label_text(&[]), "");
    }
}
