//! Frame decoding: PNG images and `velo_lidar` CSV point clouds, straight
//! into a caller's buffer.

use super::{FrameShape, ReadError};
use ecofusion_types::LidarPoint;
use std::io::BufReader;
use std::path::Path;

/// Decodes the PNG at `path` into `buf` as tightly packed 8-bit pixels with
/// `channels` channels (1 = Gray8, 3 = RGB8). Other colour types are
/// converted: gray to RGB by replication, RGB to gray by its first channel
/// (RADIATE radar PNGs saved through OpenCV carry three equal channels), alpha
/// dropped, 16-bit cut to 8. Decodes directly into `buf` when the file already
/// has the wanted format.
pub fn decode_png_into(path: &Path, channels: usize, buf: &mut [u8]) -> Result<FrameShape, ReadError> {
    let file = std::fs::File::open(path).map_err(|e| ReadError::io(path, e))?;
    let png_err = |e: png::DecodingError| ReadError::Png { path: path.to_owned(), msg: e.to_string() };
    let mut decoder = png::Decoder::new(BufReader::new(file));
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder.read_info().map_err(png_err)?;
    let (width, height) = reader.info().size();
    let (color, depth) = reader.output_color_type();
    if depth != png::BitDepth::Eight {
        return Err(ReadError::Png { path: path.to_owned(), msg: format!("unsupported bit depth {depth:?}") });
    }
    let src_channels = color.samples();
    let needed = width as usize * height as usize * channels;
    if buf.len() < needed {
        return Err(ReadError::BufferTooSmall { path: path.to_owned(), needed, available: buf.len() });
    }
    let shape = FrameShape::Image { width, height, stride: width * channels as u32 };
    if src_channels == channels {
        reader.next_frame(&mut buf[..needed]).map_err(png_err)?;
        return Ok(shape);
    }
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| ReadError::Png { path: path.to_owned(), msg: "image too large".into() })?;
    let mut tmp = vec![0u8; size];
    reader.next_frame(&mut tmp).map_err(png_err)?;
    let px = width as usize * height as usize;
    for i in 0..px {
        let s = &tmp[i * src_channels..(i + 1) * src_channels];
        let d = &mut buf[i * channels..(i + 1) * channels];
        match (src_channels, channels) {
            (1 | 2, 3) => d.fill(s[0]),
            (_, 1) => d[0] = s[0],
            (4, 3) => d.copy_from_slice(&s[..3]),
            _ => {
                return Err(ReadError::Png {
                    path: path.to_owned(),
                    msg: format!("cannot convert {src_channels} channels to {channels}"),
                });
            }
        }
    }
    Ok(shape)
}

/// Parses a `velo_lidar` CSV (`x,y,z,intensity,ring` per line, no header)
/// into packed [`LidarPoint`]s in `buf`, returning the point count. Blank
/// lines are skipped; a line with a wrong field count or a value that is not
/// a finite number (ring: an integer 0..=255, written as `5` or `5.0`) is an
/// error naming the line.
pub fn decode_lidar_csv(path: &Path, text: &[u8], buf: &mut [u8]) -> Result<u32, ReadError> {
    let text = std::str::from_utf8(text).map_err(|e| {
        let line = text[..e.valid_up_to()].iter().filter(|&&b| b == b'\n').count() + 1;
        ReadError::line(path, line, "not UTF-8 text")
    })?;
    let size = std::mem::size_of::<LidarPoint>();
    let capacity = buf.len() / size;
    let mut count = 0usize;
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let line_no = i + 1;
        let mut v = [0f32; 5];
        let mut n = 0;
        for field in line.split(',') {
            if n == 5 {
                return Err(ReadError::line(path, line_no, format!("more than 5 fields in `{line}`")));
            }
            v[n] = field.trim().parse::<f32>().ok().filter(|x| x.is_finite()).ok_or_else(|| {
                ReadError::line(path, line_no, format!("field {} `{}` is not a number", n + 1, field.trim()))
            })?;
            n += 1;
        }
        if n != 5 {
            return Err(ReadError::line(
                path,
                line_no,
                format!("{n} fields in `{line}`, expected x,y,z,intensity,ring"),
            ));
        }
        let ring = v[4];
        if ring.fract() != 0.0 || !(0.0..=255.0).contains(&ring) {
            return Err(ReadError::line(path, line_no, format!("ring `{ring}` is not an integer 0..=255")));
        }
        if count == capacity {
            let points = text.lines().filter(|l| !l.trim().is_empty()).count();
            return Err(ReadError::BufferTooSmall {
                path: path.to_owned(),
                needed: points * size,
                available: buf.len(),
            });
        }
        let p = LidarPoint { x: v[0], y: v[1], z: v[2], intensity: v[3], ring: ring as u32 };
        buf[count * size..(count + 1) * size].copy_from_slice(bytemuck::bytes_of(&p));
        count += 1;
    }
    Ok(count as u32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_points_and_errors() {
        let p = Path::new("s/velo_lidar/000001.csv");
        let mut buf = vec![0u8; 20 * 4];
        let n = decode_lidar_csv(p, b"1.5,-2,0.25,12,3\n\n4,5,6,7,31.0\n", &mut buf).unwrap();
        assert_eq!(n, 2);
        let pts: &[LidarPoint] = bytemuck::cast_slice(&buf[..40]);
        assert_eq!(pts[1], LidarPoint { x: 4.0, y: 5.0, z: 6.0, intensity: 7.0, ring: 31 });
        let e = decode_lidar_csv(p, b"1,2,3,4,5\n1,2,x,4,5\n", &mut buf).unwrap_err();
        assert_eq!(e.line_number(), Some(2));
        assert!(e.to_string().starts_with("s/velo_lidar/000001.csv:2:"), "{e}");
        assert!(decode_lidar_csv(p, b"1,2,3,4\n", &mut buf).is_err());
        assert!(decode_lidar_csv(p, b"1,2,3,4,5,6\n", &mut buf).is_err());
        assert!(decode_lidar_csv(p, b"1,2,3,4,2.5\n", &mut buf).is_err());
        let many = "1,2,3,4,5\n".repeat(5);
        assert!(matches!(decode_lidar_csv(p, many.as_bytes(), &mut buf), Err(ReadError::BufferTooSmall { .. })));
    }
}
