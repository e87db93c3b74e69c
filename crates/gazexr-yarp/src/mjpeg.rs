//! Images over YARP's `mjpeg` carrier, pulled like a web camera: we ask an
//! image port for `GET /?action=stream`, it answers with an HTTP
//! `multipart/x-mixed-replace` stream of JPEG parts, each with its
//! `Content-Length`. YARP puts the frame's envelope (a Stamp) in a JPEG
//! comment (COM) segment. Compressed frames suit long links.
//!
//! Header lines, part lengths and decoded image sizes are all bounded.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

use super::envelope::Stamp;
use super::image::{PixelFormat, RgbImage};
use super::{Limits, Result, YarpError};

const MAX_LINE_BYTES: usize = 4096;
const MAX_HEADER_LINES: usize = 64;

/// One frame off an MJPEG stream.
#[derive(Debug, Clone)]
pub struct JpegFrame {
    pub image: RgbImage,
    pub stamp: Option<Stamp>,
    /// Size of the compressed part, bytes.
    pub jpeg_bytes: usize,
}

/// A pull connection to an image port over the `mjpeg` carrier.
pub(crate) struct MjpegReader {
    reader: BufReader<TcpStream>,
    peer: String,
    limits: Limits,
}

fn read_line<R: BufRead>(r: &mut R, peer: &str) -> Result<String> {
    let mut line = Vec::new();
    loop {
        let buf = r.fill_buf().map_err(|e| YarpError::io(peer, e))?;
        if buf.is_empty() {
            return Err(YarpError::io(
                peer,
                std::io::Error::new(std::io::ErrorKind::UnexpectedEof, "stream closed"),
            ));
        }
        let (take, done) = match buf.iter().position(|&b| b == b'\n') {
            Some(i) => (i + 1, true),
            None => (buf.len(), false),
        };
        if line.len() + take > MAX_LINE_BYTES {
            return Err(YarpError::TooLarge {
                what: "header line",
                got: (line.len() + take) as u64,
                limit: MAX_LINE_BYTES as u64,
            });
        }
        line.extend_from_slice(&buf[..take]);
        r.consume(take);
        if done {
            break;
        }
    }
    let s = String::from_utf8_lossy(&line);
    Ok(s.trim_end_matches(['\r', '\n']).to_string())
}

/// Read the header lines of one part (after skipping blank and boundary
/// lines); returns its `Content-Length`.
fn read_part_header<R: BufRead>(r: &mut R, peer: &str, limits: &Limits) -> Result<usize> {
    let mut length = None;
    let mut lines = 0;
    let mut started = false;
    loop {
        let line = read_line(r, peer)?;
        lines += 1;
        if lines > MAX_HEADER_LINES {
            return Err(YarpError::malformed(
                "too many header lines in an MJPEG part",
            ));
        }
        if !started && (line.is_empty() || line.starts_with("--")) {
            continue;
        }
        if line.is_empty() {
            break;
        }
        started = true;
        if let Some((k, v)) = line.split_once(':') {
            if k.trim().eq_ignore_ascii_case("content-length") {
                let n: usize = v.trim().parse().map_err(|_| {
                    YarpError::malformed(format!("bad Content-Length {:?}", v.trim()))
                })?;
                length = Some(n);
            }
        }
    }
    let n = length.ok_or_else(|| YarpError::malformed("MJPEG part without Content-Length"))?;
    if n > limits.max_message_bytes {
        return Err(YarpError::TooLarge {
            what: "MJPEG part",
            got: n as u64,
            limit: limits.max_message_bytes as u64,
        });
    }
    Ok(n)
}

/// Parse the next part of an MJPEG stream from any reader (tests, fuzzing).
pub fn read_frame<R: BufRead>(r: &mut R, peer: &str, limits: &Limits) -> Result<JpegFrame> {
    let n = read_part_header(r, peer, limits)?;
    // Grow with what arrives: a lying Content-Length costs only what is sent.
    let mut jpeg = Vec::new();
    let got = r
        .take(n as u64)
        .read_to_end(&mut jpeg)
        .map_err(|e| YarpError::io(peer, e))?;
    if got != n {
        return Err(YarpError::malformed(format!(
            "MJPEG part cut short: {got} of {n} bytes"
        )));
    }
    let image = decode_jpeg(&jpeg, limits)?;
    let stamp = jpeg_comment(&jpeg).and_then(|c| Stamp::parse(&c));
    Ok(JpegFrame {
        image,
        stamp,
        jpeg_bytes: n,
    })
}

/// Decode a JPEG into RGB, refusing images beyond the limits, or of
/// another size than the one expected, from their header: before a pixel
/// is decoded.
pub(crate) fn decode_jpeg(jpeg: &[u8], limits: &Limits) -> Result<RgbImage> {
    let reader =
        || image::ImageReader::with_format(std::io::Cursor::new(jpeg), image::ImageFormat::Jpeg);
    let size = reader().into_dimensions().map_err(YarpError::Jpeg)?;
    limits.check_image_size(size)?;
    let mut reader = reader();
    let mut l = image::Limits::default();
    l.max_image_width = Some(limits.max_image_side_px as u32);
    l.max_image_height = Some(limits.max_image_side_px as u32);
    l.max_alloc = Some(limits.max_message_bytes as u64);
    reader.limits(l);
    // The decoder (zune-jpeg 0.5.15) panics on some malformed JPEGs (an
    // unwrap in its AVX2 IDCT, found by fuzz/run.sh: zune-image issue 361):
    // a panic is a frame that does not decode, not the end of the camera's
    // thread. Nothing shared is left half-changed: the decoder owns all it
    // touches.
    let decoded = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| reader.decode()))
        .unwrap_or_else(|_| {
            Err(image::ImageError::Decoding(
                image::error::DecodingError::new(
                    image::error::ImageFormatHint::Exact(image::ImageFormat::Jpeg),
                    "the JPEG decoder panicked on this frame",
                ),
            ))
        });
    let img = decoded.map_err(YarpError::Jpeg)?;
    let gray = img.color().channel_count() == 1;
    let rgb = img.to_rgb8();
    Ok(RgbImage {
        width_px: rgb.width(),
        height_px: rgb.height(),
        source_format: if gray {
            PixelFormat::Mono
        } else {
            PixelFormat::Rgb
        },
        rgb: rgb.into_raw(),
    })
}

/// The text of a JPEG's first comment (COM) segment, if it has one
/// before its image data.
pub fn jpeg_comment(jpeg: &[u8]) -> Option<String> {
    if jpeg.get(0..2)? != [0xFF, 0xD8] {
        return None;
    }
    let mut i = 2;
    while i + 4 <= jpeg.len() {
        if jpeg[i] != 0xFF {
            return None;
        }
        let marker = jpeg[i + 1];
        if marker == 0xFF {
            i += 1;
            continue;
        }
        if marker == 0xDA || marker == 0xD9 {
            return None; // image data starts: no comment before it
        }
        let len = u16::from_be_bytes([jpeg[i + 2], jpeg[i + 3]]) as usize;
        if len < 2 || i + 2 + len > jpeg.len() {
            return None;
        }
        if marker == 0xFE {
            let body = &jpeg[i + 4..i + 2 + len];
            let end = body.iter().position(|&b| b == 0).unwrap_or(body.len());
            return Some(String::from_utf8_lossy(&body[..end]).into_owned());
        }
        i += 2 + len;
    }
    None
}

impl MjpegReader {
    /// Connect to an image port and start its MJPEG stream.
    pub fn connect(addr: SocketAddr, timeout: Duration, limits: Limits) -> Result<Self> {
        let peer = addr.to_string();
        let mut stream =
            TcpStream::connect_timeout(&addr, timeout).map_err(|e| YarpError::io(&peer, e))?;
        stream
            .set_read_timeout(Some(timeout))
            .map_err(|e| YarpError::io(&peer, e))?;
        stream
            .write_all(b"GET /?action=stream\n\n")
            .map_err(|e| YarpError::io(&peer, e))?;
        let mut reader = BufReader::new(stream);
        let status = read_line(&mut reader, &peer)?;
        if !(status.starts_with("HTTP/") && status.contains(" 200")) {
            return Err(YarpError::malformed(format!(
                "{peer} answered the MJPEG request with {status:?} (is the mjpeg carrier installed there?)"
            )));
        }
        let mut lines = 0;
        loop {
            let line = read_line(&mut reader, &peer)?;
            if line.is_empty() {
                break;
            }
            lines += 1;
            if lines > MAX_HEADER_LINES {
                return Err(YarpError::malformed("too many HTTP header lines"));
            }
        }
        Ok(MjpegReader {
            reader,
            peer,
            limits,
        })
    }

    pub fn set_read_timeout(&self, t: Option<Duration>) -> Result<()> {
        self.reader
            .get_ref()
            .set_read_timeout(t)
            .map_err(|e| YarpError::io(&self.peer, e))
    }

    /// Wait for and decode the next frame.
    pub(crate) fn next_frame(&mut self) -> Result<JpegFrame> {
        read_frame(&mut self.reader, &self.peer, &self.limits)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn test_jpeg(comment: Option<&str>) -> Vec<u8> {
        let img = image::RgbImage::from_fn(16, 8, |x, y| {
            image::Rgb([(x * 16) as u8, (y * 32) as u8, 128])
        });
        let mut out = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 95)
            .encode_image(&img)
            .unwrap();
        if let Some(c) = comment {
            let mut seg = vec![0xFF, 0xFE];
            seg.extend_from_slice(&((c.len() + 3) as u16).to_be_bytes());
            seg.extend_from_slice(c.as_bytes());
            seg.push(0);
            out.splice(2..2, seg);
        }
        out
    }

    fn part(jpeg: &[u8]) -> Vec<u8> {
        let mut s = format!(
            "Content-Type: image/jpeg\r\nContent-Length: {}\r\n\r\n",
            jpeg.len()
        )
        .into_bytes();
        s.extend_from_slice(jpeg);
        s.extend_from_slice(b"\r\n--boundarydonotcross\r\n");
        s
    }

    #[test]
    fn frames_and_stamps_are_read_from_a_stream() {
        let a = test_jpeg(Some("5 1765560000.5"));
        let b = test_jpeg(None);
        let mut stream = part(&a);
        stream.extend(part(&b));
        let mut r = std::io::Cursor::new(stream);
        let f = read_frame(&mut r, "test", &Limits::default()).unwrap();
        assert_eq!((f.image.width_px, f.image.height_px), (16, 8));
        assert_eq!(f.stamp.map(|s| s.seq), Some(5));
        let px = f.image.pixel(8, 4).unwrap();
        assert!(
            (px[0] as i32 - 128).abs() < 12 && (px[1] as i32 - 128).abs() < 12,
            "{px:?}"
        );
        let g = read_frame(&mut r, "test", &Limits::default()).unwrap();
        assert!(g.stamp.is_none());
        assert!(read_frame(&mut r, "test", &Limits::default()).is_err());
    }

    #[test]
    fn oversized_or_broken_parts_are_errors() {
        let limits = Limits {
            max_message_bytes: 1000,
            ..Limits::default()
        };
        let big = b"Content-Length: 99999999\r\n\r\n".to_vec();
        assert!(read_frame(&mut std::io::Cursor::new(big), "t", &limits).is_err());
        let no_len = b"Content-Type: image/jpeg\r\n\r\nxxxx".to_vec();
        assert!(read_frame(&mut std::io::Cursor::new(no_len), "t", &limits).is_err());
        let garbage = part(b"not a jpeg at all");
        assert!(read_frame(&mut std::io::Cursor::new(garbage), "t", &Limits::default()).is_err());
        let long_line = vec![b'x'; 10_000];
        assert!(read_frame(&mut std::io::Cursor::new(long_line), "t", &limits).is_err());
    }
}
