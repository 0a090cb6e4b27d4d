//! Every PNG emoface draws (the preview's curves, the blink-rate figure, the trainer's loss plot):
//! plotters' bitmap backend with an embedded DejaVu Sans, so nothing depends on system fonts or
//! libraries. Draw on the canvas [`render_png`] gives, with [`FONT`] for text.

use std::error::Error;
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;
use thiserror::Error;

/// Family name under which the embedded font is registered; plotters' `FontFamily::SansSerif`.
pub const FONT: &str = "sans-serif";

/// A figure that could not be drawn or encoded.
#[derive(Debug, Error)]
#[error("{0}")]
pub struct PlotError(pub String);

/// Register the embedded font with plotters, once per process.
fn register_font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular()).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(PlotError("the embedded font cannot be loaded".into()))
    }
}

/// Draw a `width` x `height` picture on a white canvas with `draw`, and encode it as PNG.
pub fn render_png(
    width: u32,
    height: u32,
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, Shift>) -> Result<(), Box<dyn Error>>,
) -> Result<Vec<u8>, PlotError> {
    register_font()?;
    let plot_error = |e: &dyn Error| PlotError(e.to_string());
    let mut rgb = vec![255u8; width as usize * height as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area();
        draw(&root).map_err(|e| plot_error(e.as_ref()))?;
        root.present().map_err(|e| plot_error(&e))?;
    }
    let mut png_bytes = Vec::new();
    let mut encoder = png::Encoder::new(&mut png_bytes, width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(|e| plot_error(&e))?;
    writer.write_image_data(&rgb).map_err(|e| plot_error(&e))?;
    writer.finish().map_err(|e| plot_error(&e))?;
    Ok(png_bytes)
}
