//! The drawn face as an animated GIF.
//!
//! GIF delays are whole centiseconds, so 60 fps cannot be shown (and browsers slow down delays under
//! 2 cs). The GIF runs at 30 frames a second with delays of 3, 3, 4 cs (exactly 30 fps over every three
//! frames); GIF frame `k` shows the animation frame at `k / 30` s. It loops forever.
//!
//! The face has a few flat colours and their anti-aliased blends, so one palette serves the whole
//! clip: it is learnt (NeuQuant) from a handful of frames spread over the clip, and each frame's
//! pixels are mapped to it through a cache of the colours seen so far.

use std::collections::HashMap;

use color_quant::NeuQuant;

use super::face::{self, Program};
use super::{PreviewError, face_size, frame_at};
use crate::animation::Animation;

/// Frames a second of the GIF.
pub const GIF_FPS: u32 = 30;

/// Frames the palette is learnt from.
const PALETTE_FRAMES: usize = 8;

/// NeuQuant sampling factor, 1 (best) to 30 (fastest).
const QUANTISE_SAMPLING: i32 = 10;

/// Delay of GIF frame `k`, centiseconds: 3, 3, 4, 3, 3, 4, ...
pub fn delay_cs(k: usize) -> u16 {
    if k % 3 == 2 { 4 } else { 3 }
}

/// The GIF of an animation with at least one frame, the face `width` pixels wide.
pub fn gif_bytes(anim: &Animation, width: u32) -> Result<Vec<u8>, PreviewError> {
    let (w, h) = face_size(width)?;
    let gif_error = |e: ::gif::EncodingError| PreviewError::Gif(e.to_string());
    let program: Program = face::program();
    let count = ((anim.duration_s() * f64::from(GIF_FPS)).ceil() as usize).max(1);
    let draw = |k: usize| {
        let t = frame_at(anim, k as f64 / f64::from(GIF_FPS));
        face::render(&program, &face::face_frame(&anim.frames()[t]), w, h).ok_or(
            PreviewError::Size {
                width: w,
                height: h,
            },
        )
    };
    let mut samples = Vec::new();
    for i in 0..PALETTE_FRAMES.min(count) {
        samples.extend_from_slice(&draw(i * count / PALETTE_FRAMES.min(count))?);
    }
    let quant = NeuQuant::new(QUANTISE_SAMPLING, 256, &samples);
    drop(samples);
    let mut cache: HashMap<[u8; 4], u8> = HashMap::new();

    let mut out = Vec::new();
    {
        let (w16, h16) = (w as u16, h as u16);
        let mut encoder =
            ::gif::Encoder::new(&mut out, w16, h16, &quant.color_map_rgb()).map_err(gif_error)?;
        encoder
            .set_repeat(::gif::Repeat::Infinite)
            .map_err(gif_error)?;
        for k in 0..count {
            let rgba = draw(k)?;
            let indices: Vec<u8> = rgba
                .chunks_exact(4)
                .map(|p| {
                    let key = [p[0], p[1], p[2], p[3]];
                    *cache
                        .entry(key)
                        .or_insert_with(|| quant.index_of(&key) as u8)
                })
                .collect();
            let mut frame = ::gif::Frame::from_indexed_pixels(w16, h16, indices, None);
            frame.delay = delay_cs(k);
            encoder.write_frame(&frame).map_err(gif_error)?;
        }
    }
    Ok(out)
}
