//! 8- and 16-bit PNG through the `image` crate (PNG codec only).

use image::{ExtendedColorType, ImageEncoder, codecs::png::PngEncoder};
use solvr_core::{Error, Gray8, Result};
use std::path::Path;

/// Reads a PNG as 8-bit grey; colour or 16-bit images are converted (luma, top byte).
pub fn read_gray8(path: &Path) -> Result<Gray8> {
    let img = image::ImageReader::open(path)
        .map_err(|e| Error::io(path, e))?
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?
        .decode()
        .map_err(|e| Error::file(path, format!("cannot decode image: {e}")))?;
    let g = match img {
        image::DynamicImage::ImageLuma8(g) => g,
        other => other.to_luma8(),
    };
    let (w, h) = (g.width() as usize, g.height() as usize);
    Ok(Gray8::new(w, h, g.into_raw()))
}

/// Width and height from the header alone.
pub fn image_size(path: &Path) -> Result<(usize, usize)> {
    let (w, h) = image::image_dimensions(path).map_err(|e| match e {
        image::ImageError::IoError(io) => Error::io(path, io),
        e => Error::file(path, format!("cannot read image header: {e}")),
    })?;
    Ok((w as usize, h as usize))
}

pub fn write_gray8(path: &Path, img: &Gray8) -> Result<()> {
    check_len(path, img.width, img.height, 1, img.data.len())?;
    encode(
        path,
        img.width,
        img.height,
        &img.data,
        ExtendedColorType::L8,
    )
}

pub fn write_gray16(path: &Path, width: usize, height: usize, data: &[u16]) -> Result<()> {
    check_len(path, width, height, 1, data.len())?;
    // The encoder takes native-endian samples and writes PNG's big-endian itself.
    let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_ne_bytes()).collect();
    encode(path, width, height, &bytes, ExtendedColorType::L16)
}

pub fn write_rgb8(path: &Path, width: usize, height: usize, rgb: &[u8]) -> Result<()> {
    check_len(path, width, height, 3, rgb.len())?;
    encode(path, width, height, rgb, ExtendedColorType::Rgb8)
}

fn check_len(path: &Path, w: usize, h: usize, ch: usize, len: usize) -> Result<()> {
    if w == 0 || h == 0 || w * h * ch != len || w > u32::MAX as usize || h > u32::MAX as usize {
        return Err(Error::invalid(format!(
            "{}: image {w}x{h}x{ch} does not match {len} samples",
            path.display()
        )));
    }
    Ok(())
}

fn encode(path: &Path, w: usize, h: usize, bytes: &[u8], ty: ExtendedColorType) -> Result<()> {
    let mut buf = Vec::new();
    PngEncoder::new(&mut buf)
        .write_image(bytes, w as u32, h as u32, ty)
        .map_err(|e| Error::file(path, format!("cannot encode PNG: {e}")))?;
    solvr_core::atomic::write_atomic(path, &buf)
}

/// Reads a 16-bit grey PNG (depth / disparity maps).
pub fn read_gray16(path: &Path) -> Result<(usize, usize, Vec<u16>)> {
    let img = image::ImageReader::open(path)
        .map_err(|e| Error::io(path, e))?
        .decode()
        .map_err(|e| Error::file(path, format!("cannot decode image: {e}")))?
        .to_luma16();
    Ok((img.width() as usize, img.height() as usize, img.into_raw()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips() {
        let dir = crate::testutil::tmpdir("png");
        let g = Gray8::new(3, 2, vec![0, 1, 2, 253, 254, 255]);
        let p = dir.join("g.png");
        write_gray8(&p, &g).unwrap();
        assert_eq!(read_gray8(&p).unwrap(), g);
        assert_eq!(image_size(&p).unwrap(), (3, 2));
        let d = vec![0u16, 1, 256, 65535];
        write_gray16(&p, 2, 2, &d).unwrap();
        assert_eq!(read_gray16(&p).unwrap(), (2, 2, d));
        write_rgb8(&p, 1, 1, &[255, 0, 0]).unwrap();
        assert_eq!(read_gray8(&p).unwrap().width, 1);
        assert!(write_gray16(&p, 3, 2, &[0; 5]).is_err());
        std::fs::write(&p, b"not a png").unwrap();
        let e = read_gray8(&p).unwrap_err().to_string();
        assert!(e.contains("g.png"), "{e}");
    }
}
