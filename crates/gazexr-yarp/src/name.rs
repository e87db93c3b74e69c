//! The YARP name server (`yarpserver`): where it is, and what it says
//! about ports (query, register, unregister).
//!
//! It is found as YARP's own tools find it: the `yarp.conf` file (written
//! by `yarp conf IP PORT`) in `$YARP_CONFIG_HOME`, else
//! `$XDG_CONFIG_HOME/yarp`, else `~/.config/yarp`; a config may name it
//! instead. It takes Bottles over the `tcp` carrier and answers in text
//! lines (`registration name /x ip H port P type tcp`).

use std::net::{SocketAddr, ToSocketAddrs};
use std::path::{Path, PathBuf};
use std::time::Duration;

use super::bottle::Value;
use super::wire::Connection;
use super::{error_chain, Limits, Result, YarpError};

/// Where a port listens, as the name server reports it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Contact {
    pub name: String,
    pub host: String,
    pub port: u16,
    pub carrier: String,
}

impl Contact {
    pub fn socket_addr(&self) -> Result<SocketAddr> {
        resolve_within(&self.host, self.port, RESOLVE_TIMEOUT)
    }
}

/// The longest a host name may take to resolve.
pub const RESOLVE_TIMEOUT: Duration = Duration::from_secs(2);

/// `host:port` as an address, within `timeout`: the system's resolver has no
/// timeout of its own, so a name is resolved on a thread of its own, which
/// is left to finish alone if it takes longer. An address needs no resolving.
pub fn resolve_within(host: &str, port: u16, timeout: Duration) -> Result<SocketAddr> {
    if let Ok(ip) = host.parse::<std::net::IpAddr>() {
        return Ok(SocketAddr::new(ip, port));
    }
    let (tx, rx) = std::sync::mpsc::channel();
    let name = host.to_owned();
    let spawned = std::thread::Builder::new()
        .name("yarp-resolve".into())
        .spawn(move || {
            let _ = tx.send(
                (name.as_str(), port)
                    .to_socket_addrs()
                    .map(|mut a| a.next()),
            );
        });
    let peer = format!("{host}:{port}");
    spawned.map_err(|e| YarpError::io(&peer, e))?;
    match rx.recv_timeout(timeout) {
        Ok(Ok(Some(addr))) => Ok(addr),
        Ok(Ok(None)) => Err(YarpError::NameServer(format!("cannot resolve {host}"))),
        Ok(Err(e)) => Err(YarpError::io(peer, e)),
        Err(_) => Err(YarpError::NameServer(format!(
            "resolving {host} took longer than {timeout:?}"
        ))),
    }
}

/// The directory holding YARP's configuration, as YARP computes it.
pub(crate) fn yarp_config_home() -> Option<PathBuf> {
    if let Some(d) = std::env::var_os("YARP_CONFIG_HOME").filter(|d| !d.is_empty()) {
        return Some(PathBuf::from(d));
    }
    if let Some(d) = std::env::var_os("XDG_CONFIG_HOME").filter(|d| !d.is_empty()) {
        return Some(PathBuf::from(d).join("yarp"));
    }
    std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".config").join("yarp"))
}

/// Parse a `yarp.conf`: either `HOST PORT [MODE]` or a `[name]` group with
/// `host` and `port` lines.
pub fn parse_yarp_conf(text: &str) -> Option<(String, u16)> {
    let trimmed = text.trim_start();
    if trimmed.starts_with('[') {
        let mut in_name = false;
        let (mut host, mut port) = (None, None);
        for line in trimmed.lines() {
            let line = line.trim();
            if line.starts_with('[') {
                in_name = line == "[name]";
                continue;
            }
            if !in_name {
                continue;
            }
            let mut it = line.split_whitespace();
            match (it.next(), it.next()) {
                (Some("host"), Some(h)) => host = Some(h.trim_matches('"').to_string()),
                (Some("port"), Some(p)) => port = p.parse().ok(),
                _ => {}
            }
        }
        return Some((host?, port?));
    }
    let mut it = text
        .split(|c: char| c.is_whitespace() || c == '"')
        .filter(|s| !s.is_empty());
    let host = it.next()?.to_string();
    let port = it.next()?.parse().ok()?;
    Some((host, port))
}

/// The name server's address from the `yarp.conf` under `dir`.
pub(crate) fn from_config_dir(dir: &Path) -> Result<(String, u16)> {
    let file = dir.join("yarp.conf");
    let text = std::fs::read_to_string(&file).map_err(|e| {
        YarpError::NameServer(format!(
            "cannot read {} ({e}); run `yarp conf IP PORT` or name the server in the config",
            file.display()
        ))
    })?;
    parse_yarp_conf(&text)
        .ok_or_else(|| YarpError::NameServer(format!("{} has no host and port", file.display())))
}

/// A client of the name server.
#[derive(Debug, Clone)]
pub struct NameServer {
    pub host: String,
    pub port: u16,
    pub timeout: Duration,
    pub limits: Limits,
}

impl NameServer {
    pub fn new(host: impl Into<String>, port: u16) -> Self {
        NameServer {
            host: host.into(),
            port,
            // Each exchange with the name server ends within this (a
            // deadline), so start-up, Ctrl-C and giving way stay prompt.
            timeout: Duration::from_secs(2),
            limits: Limits::default(),
        }
    }

    /// The server named in YARP's own config (see the module doc).
    pub fn from_yarp_config() -> Result<Self> {
        let dir = yarp_config_home()
            .ok_or_else(|| YarpError::NameServer("no YARP config directory (no HOME)".into()))?;
        let (host, port) = from_config_dir(&dir)?;
        Ok(NameServer::new(host, port))
    }

    fn addr(&self) -> Result<SocketAddr> {
        Contact {
            name: "/root".into(),
            host: self.host.clone(),
            port: self.port,
            carrier: "tcp".into(),
        }
        .socket_addr()
    }

    /// Send one command to the name server and return its text reply.
    pub fn command(&self, cmd: &[Value]) -> Result<String> {
        let mut c = Connection::connect(self.addr()?, "anon_rpc", self.timeout, self.limits)
            .map_err(|e| {
                YarpError::NameServer(format!("{}:{}: {}", self.host, self.port, error_chain(&e)))
            })?;
        let reply = c.rpc_text(cmd)?;
        c.close();
        Ok(reply)
    }

    /// Whether the name server answers (one query, within the deadline): a
    /// port that is not registered is an answer; no answer is the error.
    pub fn check(&self) -> Result<()> {
        match self.query("/gazexr/name-server-check") {
            Ok(_) | Err(YarpError::NotRegistered(_)) => Ok(()),
            Err(e) => Err(e),
        }
    }

    /// Where `port_name` listens.
    pub fn query(&self, port_name: &str) -> Result<Contact> {
        let reply = self.command(&[Value::str("query"), Value::str(port_name)])?;
        parse_registration(&reply)
            .filter(|c| c.port != 0 && c.host != "none")
            .ok_or_else(|| YarpError::NotRegistered(port_name.to_string()))
    }

    /// This machine's address on the way to the name server: what a port
    /// listening on all interfaces registers, so peers get an address they
    /// can connect to (not `0.0.0.0`). A UDP socket "connected" there sends
    /// nothing; it only picks the route.
    pub fn local_ip_toward(&self) -> Option<std::net::IpAddr> {
        let server = resolve_within(&self.host, self.port, RESOLVE_TIMEOUT).ok()?;
        let any: std::net::IpAddr = if server.is_ipv4() {
            std::net::Ipv4Addr::UNSPECIFIED.into()
        } else {
            std::net::Ipv6Addr::UNSPECIFIED.into()
        };
        let socket = std::net::UdpSocket::bind((any, 0)).ok()?;
        socket.connect(server).ok()?;
        Some(socket.local_addr().ok()?.ip())
    }

    /// Register `port_name` at `host:port` with `carrier`.
    pub(crate) fn register(
        &self,
        port_name: &str,
        host: &str,
        port: u16,
        carrier: &str,
    ) -> Result<Contact> {
        let reply = self.command(&[
            Value::str("register"),
            Value::str(port_name),
            Value::str(carrier),
            Value::str(host),
            Value::Int32(port as i32),
        ])?;
        let c = parse_registration(&reply).ok_or_else(|| {
            YarpError::NameServer(format!(
                "unexpected reply to register {port_name}: {reply:?}"
            ))
        })?;
        if c.port != port {
            return Err(YarpError::NameServer(format!(
                "asked to register {port_name} at port {port}, the server chose {}",
                c.port
            )));
        }
        Ok(c)
    }

    /// Remove `port_name`'s registration.
    pub(crate) fn unregister(&self, port_name: &str) -> Result<()> {
        self.command(&[Value::str("unregister"), Value::str(port_name)])?;
        Ok(())
    }
}

/// The first `registration name /x ip 1.2.3.4 port 10002 type tcp` line.
pub fn parse_registration(reply: &str) -> Option<Contact> {
    let line = reply
        .lines()
        .map(str::trim)
        .find(|l| l.starts_with("registration "))?;
    let words: Vec<&str> = line
        .split_whitespace()
        .map(|w| w.trim_matches('"'))
        .collect();
    let value = |key: &str| {
        words
            .iter()
            .position(|w| *w == key)
            .and_then(|i| words.get(i + 1))
            .copied()
    };
    Some(Contact {
        name: value("name")?.to_string(),
        host: value("ip")?.to_string(),
        port: value("port")?.parse().ok()?,
        carrier: value("type").unwrap_or("tcp").to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_yarp_conf_forms_parse() {
        assert_eq!(
            parse_yarp_conf("127.0.0.1 10111 yarp\n"),
            Some(("127.0.0.1".into(), 10111))
        );
        assert_eq!(
            parse_yarp_conf("[name]\nhost 10.0.0.2\nport 10000\n"),
            Some(("10.0.0.2".into(), 10000))
        );
        assert_eq!(parse_yarp_conf(""), None);
        assert_eq!(parse_yarp_conf("host notaport"), None);
    }

    #[test]
    fn registration_reply_parses() {
        // yarpserver 3.5's answer to `query /icub/head/rpc:i`.
        let reply = "registration name /icub/head/rpc:i ip 127.0.0.1 port 10115 type tcp\r\n";
        let c = parse_registration(reply).unwrap();
        assert_eq!(c.name, "/icub/head/rpc:i");
        assert_eq!(c.host, "127.0.0.1");
        assert_eq!(c.port, 10115);
        assert_eq!(c.carrier, "tcp");
        // An unknown port gets no registration line at all.
        assert!(parse_registration("").is_none());
        assert!(parse_registration("registration name /x ip h port notaport").is_none());
    }

    #[test]
    fn config_dir_follows_yarp_config_home() {
        let dir = std::env::temp_dir().join(format!("gazexr-yarpconf-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("yarp.conf"), "127.0.0.1 10222 yarp\n").unwrap();
        assert_eq!(from_config_dir(&dir).unwrap(), ("127.0.0.1".into(), 10222));
        let err = from_config_dir(&dir.join("missing")).unwrap_err();
        assert!(err.to_string().contains("yarp conf"), "{err}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
