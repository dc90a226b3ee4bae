use crate::error::VisionError;

/// Largest width or height accepted. Raw moments stay exact integers in `u64`, and below
/// 2^53 (so exact in `f64`, as OpenCV's are) up to 2048x2048.
pub const MAX_DIMENSION: usize = 4096;

fn check_dims(width: usize, height: usize) -> Result<(), VisionError> {
    if width == 0 || height == 0 {
        return Err(VisionError::EmptyImage { width, height });
    }
    if width > MAX_DIMENSION || height > MAX_DIMENSION {
        return Err(VisionError::ImageTooLarge {
            width,
            height,
            max: MAX_DIMENSION,
        });
    }
    Ok(())
}

fn check_buffer(
    len: usize,
    width: usize,
    height: usize,
    stride: usize,
    channels: usize,
) -> Result<(), VisionError> {
    check_dims(width, height)?;
    let min = width * channels;
    if stride < min {
        return Err(VisionError::StrideTooSmall { stride, width, min });
    }
    // The last row need not be padded to the full stride.
    let needed = stride * (height - 1) + min;
    if len < needed {
        return Err(VisionError::BufferTooSmall {
            len,
            width,
            height,
            stride,
            needed,
        });
    }
    Ok(())
}

/// An RGB8 frame in borrowed memory (the frame lives in shared memory and is never
/// copied). Channel order R, G, B; `stride` in bytes between row starts.
#[derive(Debug, Clone, Copy)]
pub struct RgbView<'a> {
    data: &'a [u8],
    width: usize,
    height: usize,
    stride: usize,
}

impl<'a> RgbView<'a> {
    pub fn new(
        data: &'a [u8],
        width: usize,
        height: usize,
        stride: usize,
    ) -> Result<Self, VisionError> {
        check_buffer(data.len(), width, height, stride, 3)?;
        Ok(Self {
            data,
            width,
            height,
            stride,
        })
    }

    /// A tightly packed frame (stride = 3 * width).
    pub fn packed(data: &'a [u8], width: usize, height: usize) -> Result<Self, VisionError> {
        Self::new(data, width, height, width * 3)
    }

    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }
    pub fn stride(&self) -> usize {
        self.stride
    }

    /// Row `y` as `3 * width` bytes.
    ///
    /// Panics if `y >= height` (an internal indexing bug, not a data condition).
    pub fn row(&self, y: usize) -> &'a [u8] {
        let start = y * self.stride;
        &self.data[start..start + self.width * 3]
    }

    pub fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let r = self.row(y);
        [r[3 * x], r[3 * x + 1], r[3 * x + 2]]
    }
}

/// A single-channel 8-bit image in borrowed memory (a back-projection or a mask).
#[derive(Debug, Clone, Copy)]
pub struct GrayView<'a> {
    data: &'a [u8],
    width: usize,
    height: usize,
    stride: usize,
}

impl<'a> GrayView<'a> {
    pub fn new(
        data: &'a [u8],
        width: usize,
        height: usize,
        stride: usize,
    ) -> Result<Self, VisionError> {
        check_buffer(data.len(), width, height, stride, 1)?;
        Ok(Self {
            data,
            width,
            height,
            stride,
        })
    }
    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }
    pub fn row(&self, y: usize) -> &'a [u8] {
        let start = y * self.stride;
        &self.data[start..start + self.width]
    }
    pub fn get(&self, x: usize, y: usize) -> u8 {
        self.row(y)[x]
    }
}

/// An owned, tightly packed single-channel 8-bit image.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GrayImage {
    data: Vec<u8>,
    width: usize,
    height: usize,
}

impl GrayImage {
    pub fn new(width: usize, height: usize) -> Result<Self, VisionError> {
        check_dims(width, height)?;
        Ok(Self {
            data: vec![0; width * height],
            width,
            height,
        })
    }

    pub fn from_vec(data: Vec<u8>, width: usize, height: usize) -> Result<Self, VisionError> {
        check_buffer(data.len(), width, height, width, 1)?;
        if data.len() != width * height {
            return Err(VisionError::BufferTooSmall {
                len: data.len(),
                width,
                height,
                stride: width,
                needed: width * height,
            });
        }
        Ok(Self {
            data,
            width,
            height,
        })
    }

    /// For sizes that come from an already validated image.
    pub(crate) fn from_raw(data: Vec<u8>, width: usize, height: usize) -> Self {
        debug_assert_eq!(data.len(), width * height);
        Self {
            data,
            width,
            height,
        }
    }

    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }
    pub fn as_slice(&self) -> &[u8] {
        &self.data
    }
    pub fn as_mut_slice(&mut self) -> &mut [u8] {
        &mut self.data
    }
    /// The luma of an RGB image (ITU-R BT.601 weights, rounded): what the outline and
    /// corner helpers look for edges in.
    pub fn luma(rgb: &RgbView<'_>) -> GrayImage {
        let (w, h) = (rgb.width(), rgb.height());
        let mut data = Vec::with_capacity(w * h);
        for y in 0..h {
            data.extend(rgb.row(y)[..w * 3].chunks_exact(3).map(|p| {
                // Integer weights summing to 2^16: 0.299, 0.587, 0.114.
                let l = 19595 * u32::from(p[0]) + 38470 * u32::from(p[1]) + 7471 * u32::from(p[2]);
                ((l + 32768) >> 16) as u8
            }));
        }
        GrayImage {
            data,
            width: w,
            height: h,
        }
    }

    pub fn view(&self) -> GrayView<'_> {
        GrayView {
            data: &self.data,
            width: self.width,
            height: self.height,
            stride: self.width,
        }
    }
    pub fn get(&self, x: usize, y: usize) -> u8 {
        self.data[y * self.width + x]
    }
    pub fn row_mut(&mut self, y: usize) -> &mut [u8] {
        let w = self.width;
        &mut self.data[y * w..(y + 1) * w]
    }

    /// `self &= other`, as the camshift sample's `prob &= mask`.
    pub fn and_assign(&mut self, other: &GrayImage) -> Result<(), VisionError> {
        if self.width != other.width || self.height != other.height {
            return Err(VisionError::SizeMismatch {
                a_width: self.width,
                a_height: self.height,
                b_width: other.width,
                b_height: other.height,
            });
        }
        for (a, b) in self.data.iter_mut().zip(&other.data) {
            *a &= *b;
        }
        Ok(())
    }

    /// Reallocates only when the size changes.
    pub(crate) fn resize(&mut self, width: usize, height: usize) {
        if self.width != width || self.height != height {
            self.width = width;
            self.height = height;
            self.data.clear();
            self.data.resize(width * height, 0);
        }
    }
}

#[cfg(test)]
mod luma_tests {
    use super::*;

    #[test]
    fn luma_weighs_the_channels_as_bt601() {
        let px = [
            255u8, 0, 0, 0, 255, 0, 0, 0, 255, 255, 255, 255, 10, 20, 30, 0, 0, 0,
        ];
        let v = RgbView::new(&px, 3, 2, 9).unwrap();
        let g = GrayImage::luma(&v);
        // 0.299*255, 0.587*255, 0.114*255, 255, 0.299*10+0.587*20+0.114*30.
        assert_eq!(g.as_slice(), &[76, 150, 29, 255, 18, 0]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rgb_view_validates_each_field() {
        let buf = vec![0u8; 100];
        assert!(matches!(
            RgbView::new(&buf, 0, 5, 30),
            Err(VisionError::EmptyImage { .. })
        ));
        assert!(matches!(
            RgbView::new(&buf, 10, 3, 29),
            Err(VisionError::StrideTooSmall { min: 30, .. })
        ));
        // 4 rows of stride 30 need 3*30+30 = 120 bytes.
        assert!(matches!(
            RgbView::new(&buf, 10, 4, 30),
            Err(VisionError::BufferTooSmall { needed: 120, .. })
        ));
        assert!(matches!(
            RgbView::new(&buf, 5000, 1, 15000),
            Err(VisionError::ImageTooLarge { .. })
        ));
        // Padded stride, unpadded last row: 2*40 + 30 = 110 > 100 fails, 2 rows fit.
        assert!(RgbView::new(&buf, 10, 3, 40).is_err());
        let v = RgbView::new(&buf, 10, 2, 40).unwrap();
        assert_eq!(v.row(1).len(), 30);
    }

    #[test]
    fn rgb_view_reads_through_stride() {
        let mut buf = vec![0u8; 2 * 8];
        buf[8] = 1;
        buf[9] = 2;
        buf[10] = 3;
        let v = RgbView::new(&buf, 2, 2, 8).unwrap();
        assert_eq!(v.pixel(0, 1), [1, 2, 3]);
        assert_eq!(v.pixel(1, 0), [0, 0, 0]);
    }

    #[test]
    fn and_assign_checks_sizes() {
        let mut a = GrayImage::from_vec(vec![0xff, 0x0f, 0xf0, 0], 2, 2).unwrap();
        let b = GrayImage::from_vec(vec![0x3c, 0xff, 0, 0xff], 2, 2).unwrap();
        a.and_assign(&b).unwrap();
        assert_eq!(a.as_slice(), &[0x3c, 0x0f, 0, 0]);
        let c = GrayImage::new(3, 2).unwrap();
        assert!(a.and_assign(&c).is_err());
    }
}
