//! PNG helpers for looking at rendered images and for golden-image tests.
//!
//! Conversions: grey `[0, 1]` to 8 bits (`round(255 g)`); depth to 16 bits in millimetres
//! (lossless to 1 mm up to 65.5 m) or to an 8-bit picture (near bright, far dark) for people;
//! segmentation to 0 / 255; object ids to a fixed colour per id.

use std::io::{BufReader, BufWriter};
use std::path::Path;

/// A decoded 8- or 16-bit single-channel or RGB PNG.
#[derive(Clone, Debug, PartialEq)]
pub struct PngImage {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// 1 (grey) or 3 (RGB).
    pub channels: usize,
    /// Samples row-major, interleaved, widened to u16.
    pub samples: Vec<u16>,
}

/// Writes 8-bit samples (`channels` = 1 grey or 3 RGB) as a PNG.
pub fn write_png8(
    path: &Path,
    width: usize,
    height: usize,
    channels: usize,
    data: &[u8],
) -> std::io::Result<()> {
    write_png(path, width, height, channels, png::BitDepth::Eight, data)
}

/// Writes 16-bit grey samples as a PNG.
pub fn write_png16(path: &Path, width: usize, height: usize, data: &[u16]) -> std::io::Result<()> {
    let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_be_bytes()).collect();
    write_png(path, width, height, 1, png::BitDepth::Sixteen, &bytes)
}

fn write_png(
    path: &Path,
    width: usize,
    height: usize,
    channels: usize,
    depth: png::BitDepth,
    bytes: &[u8],
) -> std::io::Result<()> {
    let file = std::fs::File::create(path)?;
    let mut enc = png::Encoder::new(BufWriter::new(file), width as u32, height as u32);
    enc.set_color(if channels == 3 {
        png::ColorType::Rgb
    } else {
        png::ColorType::Grayscale
    });
    enc.set_depth(depth);
    let mut writer = enc.write_header().map_err(std::io::Error::other)?;
    writer
        .write_image_data(bytes)
        .map_err(std::io::Error::other)?;
    writer.finish().map_err(std::io::Error::other)
}

/// Reads an 8- or 16-bit grey or RGB PNG.
pub fn read_png(path: &Path) -> std::io::Result<PngImage> {
    let file = std::fs::File::open(path)?;
    let decoder = png::Decoder::new(BufReader::new(file));
    let mut reader = decoder.read_info().map_err(std::io::Error::other)?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| std::io::Error::other("PNG too large"))?;
    let mut buf = vec![0; size];
    let info = reader.next_frame(&mut buf).map_err(std::io::Error::other)?;
    let channels = match info.color_type {
        png::ColorType::Grayscale => 1,
        png::ColorType::Rgb => 3,
        other => {
            return Err(std::io::Error::other(format!(
                "unsupported PNG colour type {other:?}"
            )));
        }
    };
    let bytes = &buf[..info.buffer_size()];
    let samples = match info.bit_depth {
        png::BitDepth::Eight => bytes.iter().map(|&b| b as u16).collect(),
        png::BitDepth::Sixteen => bytes
            .chunks_exact(2)
            .map(|c| u16::from_be_bytes([c[0], c[1]]))
            .collect(),
        other => {
            return Err(std::io::Error::other(format!(
                "unsupported PNG bit depth {other:?}"
            )));
        }
    };
    Ok(PngImage {
        width: info.width as usize,
        height: info.height as usize,
        channels,
        samples,
    })
}

/// Grey in [0, 1] to 8 bits.
pub fn gray_to_u8(gray: &[f32]) -> Vec<u8> {
    gray.iter()
        .map(|g| (g.clamp(0.0, 1.0) * 255.0).round() as u8)
        .collect()
}

/// Depth in metres to 16-bit millimetres (saturating).
pub fn depth_to_mm(depth: &[f32]) -> Vec<u16> {
    depth
        .iter()
        .map(|d| (d.max(0.0) * 1000.0).round().min(65535.0) as u16)
        .collect()
}

/// Depth in metres to an 8-bit picture: `near_m` white, `far_m` and beyond black, holes (0) black.
pub fn depth_to_u8(depth: &[f32], near_m: f32, far_m: f32) -> Vec<u8> {
    depth
        .iter()
        .map(|&d| {
            if d <= 0.0 {
                0
            } else {
                (255.0 * (1.0 - ((d - near_m) / (far_m - near_m)).clamp(0.0, 1.0))).round() as u8
            }
        })
        .collect()
}

/// Segmentation in [0, 1] to 0..=255.
pub fn seg_to_u8(seg: &[f32]) -> Vec<u8> {
    gray_to_u8(seg)
}

/// Object ids to RGB: black for none, fixed distinct colours otherwise.
pub fn ids_to_rgb(ids: &[u8]) -> Vec<u8> {
    ids.iter()
        .flat_map(|&id| {
            if id == 0 {
                [0, 0, 0]
            } else {
                let h = (id as u32).wrapping_mul(2654435761);
                [
                    (h >> 24) as u8 | 0x40,
                    (h >> 16) as u8 | 0x40,
                    (h >> 8) as u8 | 0x40,
                ]
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trip() {
        let dir = std::env::temp_dir().join(format!("renderer-png-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let g: Vec<u8> = (0..60).map(|i| (i * 4) as u8).collect();
        write_png8(&dir.join("g.png"), 10, 6, 1, &g).unwrap();
        let r = read_png(&dir.join("g.png")).unwrap();
        assert_eq!((r.width, r.height, r.channels), (10, 6, 1));
        assert_eq!(r.samples, g.iter().map(|&v| v as u16).collect::<Vec<_>>());
        let d: Vec<u16> = (0..60).map(|i| i * 1000 + 7).collect();
        write_png16(&dir.join("d.png"), 10, 6, &d).unwrap();
        assert_eq!(read_png(&dir.join("d.png")).unwrap().samples, d);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
