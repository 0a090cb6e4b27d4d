//! The main control curves over time, as a PNG (plotters) and as data for the HTML player.
//!
//! Panels, top to bottom: the speech waveform (when there is speech), then [`PANELS`]: jaw, mouth
//! corners, brows, blinks and gaze, each curve one face-board control.

use plotters::prelude::*;

use super::PreviewError;
use crate::animation::Animation;
use crate::audio::{SAMPLE_RATE, Speech};
use crate::plot::{FONT, render_png};
use crate::rig::Rig;

/// A panel of curves: a title and (label, control, colour) per curve.
pub struct Panel {
    /// Title shown on the panel.
    pub title: &'static str,
    /// The curves.
    pub curves: &'static [(&'static str, &'static str, (u8, u8, u8))],
}

const BLUE: (u8, u8, u8) = (31, 119, 180);
const ORANGE: (u8, u8, u8) = (230, 120, 20);
const GREEN: (u8, u8, u8) = (44, 160, 44);
const RED: (u8, u8, u8) = (214, 39, 40);
const PURPLE: (u8, u8, u8) = (148, 103, 189);

/// The panels of the curve plots. `L`/`R` are the character's left and right.
pub const PANELS: [Panel; 5] = [
    Panel {
        title: "jaw",
        curves: &[
            ("open", "CTRL_C_jaw-translateY", BLUE),
            ("sideways", "CTRL_C_jaw-translateX", ORANGE),
        ],
    },
    Panel {
        title: "mouth corners",
        curves: &[
            ("L pull", "CTRL_L_mouth_cornerPull-translateY", BLUE),
            ("R pull", "CTRL_R_mouth_cornerPull-translateY", ORANGE),
            ("L depress", "CTRL_L_mouth_cornerDepress-translateY", GREEN),
            ("R depress", "CTRL_R_mouth_cornerDepress-translateY", RED),
        ],
    },
    Panel {
        title: "brows",
        curves: &[
            ("L raise in", "CTRL_L_brow_raiseIn-translateY", BLUE),
            ("R raise in", "CTRL_R_brow_raiseIn-translateY", ORANGE),
            ("L raise out", "CTRL_L_brow_raiseOut-translateY", GREEN),
            ("L down", "CTRL_L_brow_down-translateY", RED),
            ("R down", "CTRL_R_brow_down-translateY", PURPLE),
        ],
    },
    Panel {
        title: "blinks",
        curves: &[
            ("L blink", "CTRL_L_eye_blink-translateY", BLUE),
            ("R blink", "CTRL_R_eye_blink-translateY", ORANGE),
        ],
    },
    Panel {
        title: "gaze",
        curves: &[
            ("X", "CTRL_C_eye-translateX", BLUE),
            ("Y", "CTRL_C_eye-translateY", ORANGE),
        ],
    },
];

/// Width of the curves PNG, pixels.
const WIDTH: u32 = 1400;
/// Height of one panel, pixels.
const PANEL_HEIGHT: u32 = 150;

/// The y range of a panel: the face board's range of its controls, so that a panel keeps its scale
/// from clip to clip (0..1, or -1..1 with signed controls, narrowed to what the data needs).
pub fn panel_range(anim: &Animation, panel: &Panel) -> (f32, f32) {
    let rig = Rig::metahuman();
    let (mut lo, mut hi) = (0.0f32, 0.0f32);
    for &(_, control, _) in panel.curves {
        let c = rig.column(control);
        for f in anim.frames() {
            lo = lo.min(f[c]);
            hi = hi.max(f[c]);
        }
    }
    // Round out to the next 0.25 with some head room, and never flatter than 0..0.25.
    let step = 0.25;
    let lo = if lo < 0.0 {
        ((lo - 0.02) / step).floor() * step
    } else {
        0.0
    };
    let hi = (((hi + 0.02) / step).ceil() * step).max(lo + step);
    (lo, hi)
}

/// Min and max of the samples in each of `columns` equal slices of the clip: a waveform's envelope.
pub fn envelope(speech: &Speech, duration_s: f64, columns: usize) -> Vec<(f32, f32)> {
    let samples = speech.samples();
    let total = ((duration_s * f64::from(SAMPLE_RATE)) as usize).min(samples.len());
    (0..columns)
        .map(|i| {
            let a = i * total / columns;
            let b = ((i + 1) * total / columns).max(a + 1).min(total);
            samples[a.min(total)..b]
                .iter()
                .fold((0.0f32, 0.0f32), |(lo, hi), &s| (lo.min(s), hi.max(s)))
        })
        .collect()
}

fn rgb(c: (u8, u8, u8)) -> RGBColor {
    RGBColor(c.0, c.1, c.2)
}

/// The curves PNG.
pub fn png_bytes(anim: &Animation, speech: Option<&Speech>) -> Result<Vec<u8>, PreviewError> {
    let rig = Rig::metahuman();
    let panels = PANELS.len() + usize::from(speech.is_some());
    let height = PANEL_HEIGHT * panels as u32 + 40;
    let duration = anim.duration_s();
    let fps = f64::from(anim.fps());
    render_png(WIDTH, height, |root| {
        root.fill(&WHITE)?;
        let (body, footer) = root.split_vertically(height - 40);
        footer.draw(&Text::new(
            "time (s)",
            (WIDTH as i32 / 2 - 30, 8),
            (FONT, 16),
        ))?;
        let areas = body.split_evenly((panels, 1));
        let mut areas = areas.iter();
        if let Some(speech) = speech
            && let Some(area) = areas.next()
        {
            let env = envelope(speech, duration, 1200);
            let peak = env
                .iter()
                .fold(0.0f32, |m, &(lo, hi)| m.max(-lo).max(hi))
                .max(1e-6);
            let mut chart = ChartBuilder::on(area)
                .margin(6)
                .x_label_area_size(22)
                .y_label_area_size(60)
                .caption("speech", (FONT, 16))
                .build_cartesian_2d(0.0..duration, -1.0f64..1.0f64)?;
            chart
                .configure_mesh()
                .disable_mesh()
                .y_labels(3)
                .label_style((FONT, 12))
                .draw()?;
            let n = env.len() as f64;
            chart.draw_series(env.iter().enumerate().map(|(i, &(lo, hi))| {
                let x = duration * i as f64 / n;
                PathElement::new(
                    vec![(x, f64::from(lo / peak)), (x, f64::from(hi / peak) + 1e-3)],
                    RGBColor(90, 100, 120).stroke_width(1),
                )
            }))?;
        }
        for (panel, area) in PANELS.iter().zip(areas) {
            let (lo, hi) = panel_range(anim, panel);
            let mut chart = ChartBuilder::on(area)
                .margin(6)
                .x_label_area_size(22)
                .y_label_area_size(60)
                .caption(panel.title, (FONT, 16))
                .build_cartesian_2d(0.0..duration, f64::from(lo)..f64::from(hi))?;
            chart
                .configure_mesh()
                .x_labels(12)
                .y_labels(4)
                .light_line_style(RGBColor(235, 235, 235))
                .label_style((FONT, 12))
                .draw()?;
            for &(label, control, colour) in panel.curves {
                let c = rig.column(control);
                let colour = rgb(colour);
                chart
                    .draw_series(LineSeries::new(
                        anim.frames()
                            .iter()
                            .enumerate()
                            .map(|(t, f)| (t as f64 / fps, f64::from(f[c]))),
                        colour.stroke_width(2),
                    ))?
                    .label(label)
                    .legend(move |(x, y)| {
                        PathElement::new([(x, y), (x + 16, y)], colour.stroke_width(3))
                    });
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK.mix(0.3))
                .label_font((FONT, 12))
                .draw()?;
        }
        Ok(())
    })
    .map_err(|e| PreviewError::Plot(e.to_string()))
}
