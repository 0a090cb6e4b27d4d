//! A simple drawn face, moved by the face-board controls: jaw, lips, mouth corners, cheeks, brows,
//! lids and eyes.
//!
//! The face is defined once, here, as a [`Program`]: a fixed list of shapes (paths, fill or stroke
//! colour, optional clip) whose coordinates are variables. [`face_frame`] computes the variables of one
//! animation frame. The program's structure never depends on the values, so one program and a list of
//! per-frame variables describe the whole clip: [`render`] draws it here (tiny-skia, anti-aliased) for
//! the GIF and MP4 previews, and the HTML player draws the very same program with a canvas.
//!
//! Coordinates are in a [`DESIGN_WIDTH`] x [`DESIGN_HEIGHT`] space, `y` down, the face looking at the
//! viewer: the character's left is on the right of the picture.

use std::sync::LazyLock;

use serde::Serialize;
use tiny_skia::{
    FillRule, LineCap, LineJoin, Mask, Paint, PathBuilder, Pixmap, Rect, Stroke, Transform,
};

use crate::animation::Frame;
use crate::rig::Rig;

/// Width of the design space.
pub const DESIGN_WIDTH: f32 = 400.0;
/// Height of the design space.
pub const DESIGN_HEIGHT: f32 = 480.0;

/// Background colour of the face pictures.
pub const BACKGROUND: Rgba = Rgba(236, 240, 245, 255);

/// An sRGB colour with alpha.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct Rgba(pub u8, pub u8, pub u8, pub u8);

/// Index of a variable in a frame's list of variables.
pub type Var = u16;

/// One path segment; coordinates are variables.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Seg {
    /// Start a sub-path at (x, y).
    M(Var, Var),
    /// Line to (x, y).
    L(Var, Var),
    /// Quadratic curve: control (x, y), end (x, y).
    Q(Var, Var, Var, Var),
    /// Cubic curve: two controls, end.
    C(Var, Var, Var, Var, Var, Var),
    /// Close the sub-path.
    Z,
    /// A whole ellipse: centre (x, y), radii (rx, ry).
    E(Var, Var, Var, Var),
}

/// How a shape is painted.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub enum Ink {
    /// Filled (non-zero winding).
    Fill(Rgba),
    /// Stroked with round caps and joins, this wide.
    Stroke(Rgba, f32),
}

/// One shape of the face.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Shape {
    /// The outline.
    pub path: Vec<Seg>,
    /// Fill or stroke.
    pub ink: Ink,
    /// A variable in 0..1 that scales the colour's alpha, for features that fade in and out.
    pub alpha: Option<Var>,
    /// Draw only inside the path of this earlier shape (iris inside the eye, teeth inside the mouth).
    pub clip: Option<usize>,
}

/// The face's shapes, in drawing order.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Program {
    /// Shapes, back to front.
    pub shapes: Vec<Shape>,
    /// Number of variables a frame has.
    pub vars: usize,
}

/// Declares a set of face-board controls read into named fields, in 0..1 or -1..1 as the board has them.
macro_rules! controls {
    ($name:ident { $($field:ident: $control:literal),* $(,)? }) => {
        #[derive(Clone, Copy, Debug, Default)]
        struct $name { $($field: f32),* }
        impl $name {
            const CONTROLS: &'static [&'static str] = &[$($control),*];
            fn read(frame: &Frame, columns: &[usize]) -> Self {
                let mut values = columns.iter().map(|&c| frame[c]);
                Self { $($field: values.next().unwrap_or(0.0)),* }
            }
        }
    };
}

controls!(Centre {
    jaw_open: "CTRL_C_jaw-translateY",
    jaw_x: "CTRL_C_jaw-translateX",
    jaw_extreme: "CTRL_C_jaw_openExtreme-translateY",
    mouth_x: "CTRL_C_mouth-translateX",
    mouth_y: "CTRL_C_mouth-translateY",
    gaze_x: "CTRL_C_eye-translateX",
    gaze_y: "CTRL_C_eye-translateY",
    tongue_out: "CTRL_C_tongue_inOut-translateY",
});

// Names after `CTRL_L_` / `CTRL_R_`.
controls!(Side {
    brow_down: "brow_down-translateY",
    brow_lateral: "brow_lateral-translateY",
    brow_in: "brow_raiseIn-translateY",
    brow_out: "brow_raiseOut-translateY",
    blink: "eye_blink-translateY",
    lid_upper: "eye_eyelidU-translateY",
    squint: "eye_squintInner-translateY",
    cheek_raise: "eye_cheekRaise-translateY",
    lid_press: "eye_lidPress-translateY",
    eye_x: "eye-translateX",
    eye_y: "eye-translateY",
    pupil: "eye_pupil-translateY",
    corner_x: "mouth_corner-translateX",
    corner_y: "mouth_corner-translateY",
    corner_pull: "mouth_cornerPull-translateY",
    corner_depress: "mouth_cornerDepress-translateY",
    sharp_pull: "mouth_sharpCornerPull-translateY",
    dimple: "mouth_dimple-translateY",
    stretch: "mouth_stretch-translateY",
    upper_raise: "mouth_upperLipRaise-translateY",
    lower_depress: "mouth_lowerLipDepress-translateY",
    purse_u: "mouth_purseU-translateY",
    purse_d: "mouth_purseD-translateY",
    funnel_u: "mouth_funnelU-translateY",
    funnel_d: "mouth_funnelD-translateY",
    together_u: "mouth_lipsTogetherU-translateY",
    together_d: "mouth_lipsTogetherD-translateY",
    press_u: "mouth_pressU-translateY",
    press_d: "mouth_pressD-translateY",
    tighten_u: "mouth_tightenU-translateY",
    tighten_d: "mouth_tightenD-translateY",
    suck_blow: "mouth_suckBlow-translateY",
    roll_u: "mouth_lipsRollU-translateY",
    roll_d: "mouth_lipsRollD-translateY",
    sneer: "nose_wrinkleUpper-translateY",
    nasolabial: "nose_nasolabialDeepen-translateY",
});

/// Columns of the controls the face reads: centre, left side, right side.
struct Columns {
    centre: Vec<usize>,
    left: Vec<usize>,
    right: Vec<usize>,
}

static COLUMNS: LazyLock<Columns> = LazyLock::new(|| {
    let rig = Rig::metahuman();
    let side = |s: &str| {
        Side::CONTROLS
            .iter()
            .map(|c| rig.column(&format!("CTRL_{s}_{c}")))
            .collect()
    };
    Columns {
        centre: Centre::CONTROLS.iter().map(|c| rig.column(c)).collect(),
        left: side("L"),
        right: side("R"),
    }
});

const SKIN: Rgba = Rgba(241, 201, 170, 255);
const SKIN_SHADE: Rgba = Rgba(226, 176, 143, 255);
const LINE: Rgba = Rgba(150, 96, 80, 255);
const HAIR: Rgba = Rgba(62, 44, 36, 255);
const BROW: Rgba = Rgba(78, 52, 40, 255);
const BLUSH: Rgba = Rgba(232, 120, 110, 150);
const SCLERA: Rgba = Rgba(252, 250, 246, 255);
const IRIS: Rgba = Rgba(74, 120, 146, 255);
const PUPIL: Rgba = Rgba(24, 24, 30, 255);
const GLINT: Rgba = Rgba(255, 255, 255, 220);
const LASH: Rgba = Rgba(46, 33, 29, 255);
const LIPS: Rgba = Rgba(200, 104, 104, 255);
const MOUTH: Rgba = Rgba(74, 24, 30, 255);
const TEETH: Rgba = Rgba(246, 243, 236, 255);
const TONGUE: Rgba = Rgba(196, 92, 100, 255);

type Pt = (f32, f32);

/// Collects shapes and the variables their coordinates refer to.
struct Builder {
    vars: Vec<f32>,
    shapes: Vec<Shape>,
    path: Vec<Seg>,
}

impl Builder {
    fn var(&mut self, v: f32) -> Var {
        self.vars.push(v);
        (self.vars.len() - 1) as Var
    }
    fn xy(&mut self, p: Pt) -> (Var, Var) {
        (self.var(p.0), self.var(p.1))
    }
    fn m(&mut self, p: Pt) {
        let (x, y) = self.xy(p);
        self.path.push(Seg::M(x, y));
    }
    fn l(&mut self, p: Pt) {
        let (x, y) = self.xy(p);
        self.path.push(Seg::L(x, y));
    }
    fn q(&mut self, c: Pt, p: Pt) {
        let (cx, cy) = self.xy(c);
        let (x, y) = self.xy(p);
        self.path.push(Seg::Q(cx, cy, x, y));
    }
    fn c(&mut self, c1: Pt, c2: Pt, p: Pt) {
        let (ax, ay) = self.xy(c1);
        let (bx, by) = self.xy(c2);
        let (x, y) = self.xy(p);
        self.path.push(Seg::C(ax, ay, bx, by, x, y));
    }
    fn z(&mut self) {
        self.path.push(Seg::Z);
    }
    fn e(&mut self, centre: Pt, rx: f32, ry: f32) {
        let (x, y) = self.xy(centre);
        let (a, b) = self.xy((rx.max(0.0), ry.max(0.0)));
        self.path.push(Seg::E(x, y, a, b));
    }
    /// Finish the current path as a shape; returns its index (for clips).
    fn shape(&mut self, ink: Ink, alpha: Option<f32>, clip: Option<usize>) -> usize {
        let alpha = alpha.map(|a| self.var(a.clamp(0.0, 1.0)));
        let path = std::mem::take(&mut self.path);
        self.shapes.push(Shape {
            path,
            ink,
            alpha,
            clip,
        });
        self.shapes.len() - 1
    }
    fn fill(&mut self, colour: Rgba) -> usize {
        self.shape(Ink::Fill(colour), None, None)
    }
    fn stroke(&mut self, colour: Rgba, width: f32) -> usize {
        self.shape(Ink::Stroke(colour, width), None, None)
    }
}

/// The control point that makes a quadratic from `a` to `b` pass through `mid` at its middle.
fn through(a: Pt, mid: Pt, b: Pt) -> Pt {
    (
        2.0 * mid.0 - (a.0 + b.0) / 2.0,
        2.0 * mid.1 - (a.1 + b.1) / 2.0,
    )
}

/// Cubic controls from `a` to `b` passing through height `mid_y` at the middle; `round` in 0..1 pulls
/// the controls toward the corners, which rounds the curve (an O-shaped mouth).
fn arc(a: Pt, b: Pt, mid_y: f32, round: f32) -> (Pt, Pt) {
    let cy = (8.0 * mid_y - a.1 - b.1) / 6.0;
    let r = 0.42 - 0.32 * round.clamp(0.0, 1.0);
    let dx = b.0 - a.0;
    ((a.0 + r * dx, cy), (b.0 - r * dx, cy))
}

fn lerp(a: f32, b: f32, t: f32) -> f32 {
    a + (b - a) * t
}

/// Build the face of one set of controls: the program (always the same) and its variables.
fn build(c: &Centre, sides: [&Side; 2]) -> Builder {
    let mut b = Builder {
        vars: Vec::with_capacity(400),
        shapes: Vec::with_capacity(48),
        path: Vec::new(),
    };
    let cx = DESIGN_WIDTH / 2.0;
    // Sides in drawing order: the character's right (left of the picture), then left.
    let sided = [(sides[1], -1.0f32), (sides[0], 1.0f32)];
    let jaw = (c.jaw_open + 0.35 * c.jaw_extreme).clamp(0.0, 1.2);
    let puff = sides.iter().map(|s| s.suck_blow.max(0.0)).sum::<f32>() / 2.0;

    // Neck and ears, behind the head.
    b.m((cx - 52.0, 370.0));
    b.l((cx + 52.0, 370.0));
    b.l((cx + 60.0, DESIGN_HEIGHT));
    b.l((cx - 60.0, DESIGN_HEIGHT));
    b.z();
    b.fill(SKIN_SHADE);
    for (_, s) in sided {
        b.e((cx + s * 148.0, 238.0), 20.0, 32.0);
        b.fill(SKIN_SHADE);
    }

    // Head: the upper half is fixed, the chin follows the jaw (down when it opens, sideways with X).
    let chin = (cx + c.jaw_x * 14.0, 418.0 + jaw * 34.0);
    let half = 152.0 + puff * 10.0;
    b.m((cx, 62.0));
    b.c((cx + 92.0, 62.0), (cx + 150.0, 120.0), (cx + 150.0, 215.0));
    b.c(
        (cx + half, 300.0 + jaw * 6.0),
        (chin.0 + 70.0, chin.1 - 4.0),
        chin,
    );
    b.c(
        (chin.0 - 70.0, chin.1 - 4.0),
        (cx - half, 300.0 + jaw * 6.0),
        (cx - 150.0, 215.0),
    );
    b.c((cx - 150.0, 120.0), (cx - 92.0, 62.0), (cx, 62.0));
    b.z();
    b.fill(SKIN);

    // Hair: a cap with a soft fringe.
    b.m((cx - 156.0, 222.0));
    b.c(
        (cx - 178.0, -14.0),
        (cx + 178.0, -14.0),
        (cx + 156.0, 222.0),
    );
    b.c((cx + 146.0, 150.0), (cx + 96.0, 108.0), (cx + 10.0, 118.0));
    b.c((cx - 60.0, 104.0), (cx - 132.0, 130.0), (cx - 156.0, 222.0));
    b.z();
    b.fill(HAIR);

    // Cheeks: blush that rises and strengthens with the cheek raise, and grows when puffed.
    for (side, s) in sided {
        let raise = side.cheek_raise;
        b.e(
            (cx + s * (96.0 + puff * 6.0), 292.0 - raise * 10.0),
            26.0 + puff * 10.0,
            15.0 + raise * 3.0,
        );
        b.shape(Ink::Fill(BLUSH), Some(0.25 + 0.75 * raise), None);
    }

    // Nose: side line, base, nostrils (lifted by the sneer), and the nasolabial folds.
    b.m((cx - 10.0, 232.0));
    b.q((cx - 16.0, 272.0), (cx - 22.0, 296.0));
    b.stroke(Rgba(LINE.0, LINE.1, LINE.2, 110), 2.0);
    let sneer = sides.iter().map(|s| s.sneer).sum::<f32>() / 2.0;
    let nose_y = 304.0 - sneer * 4.0;
    b.m((cx - 20.0, nose_y - 4.0));
    b.q((cx, nose_y + 10.0), (cx + 20.0, nose_y - 4.0));
    b.stroke(LINE, 2.4);
    for (side, s) in sided {
        b.e((cx + s * 10.0, nose_y - side.sneer * 3.0), 4.5, 2.6);
        b.fill(Rgba(120, 70, 60, 200));
        let fold = (0.2 + 0.5 * side.nasolabial + 0.4 * side.sneer + 0.4 * side.corner_pull)
            .clamp(0.0, 1.0);
        b.m((cx + s * 26.0, nose_y - 6.0 - side.sneer * 4.0));
        b.q(
            (cx + s * 46.0, 328.0),
            (cx + s * (54.0 + side.corner_pull * 6.0), 352.0),
        );
        b.shape(Ink::Stroke(LINE, 2.0), Some(fold * 0.55), None);
    }

    // Brows: thick at the inner end, tapering outward.
    for (side, s) in sided {
        let down = side.brow_down * 11.0;
        let inner = (
            cx + s * (30.0 - side.brow_lateral * 8.0),
            184.0 + down + side.brow_down * 4.0 + side.brow_lateral * 3.0 - side.brow_in * 18.0,
        );
        let mid = (
            cx + s * 64.0,
            174.0 + down - (side.brow_in + side.brow_out) * 8.0,
        );
        let outer = (cx + s * 98.0, 184.0 + down - side.brow_out * 16.0);
        let top = |p: Pt, h: f32| (p.0, p.1 - h);
        let bottom = |p: Pt, h: f32| (p.0, p.1 + h);
        b.m(top(inner, 5.0));
        b.q(through(top(inner, 5.0), top(mid, 4.0), outer), outer);
        b.q(
            through(outer, bottom(mid, 3.0), bottom(inner, 4.0)),
            bottom(inner, 4.0),
        );
        b.z();
        b.fill(BROW);
    }

    // Eyes: the opening between the lids, the iris and pupil inside it, the lash line on top.
    for (side, s) in sided {
        let (ex, ey) = (cx + s * 64.0, 232.0);
        let inner = (ex - s * 31.0, ey + 2.0);
        let outer = (ex + s * 31.0, ey - 1.0);
        let lower = ey + 12.0 - side.squint * 6.0 - side.cheek_raise * 5.0 - side.lid_press * 3.0;
        let close = (side.blink + 0.3 * side.squint + 0.25 * side.lid_press).clamp(-1.0, 1.0);
        let open_top = ey - 17.0 - side.lid_upper.max(0.0) * 4.0;
        let upper = if close >= 0.0 {
            lerp(open_top, lower, close)
        } else {
            open_top + close * 6.0
        };
        let upper_c = through(inner, (ex, upper), outer);
        let lower_c = through(outer, (ex, lower), inner);
        b.m(inner);
        b.q(upper_c, outer);
        b.q(lower_c, inner);
        b.z();
        let eye = b.fill(SCLERA);
        let gx = (c.gaze_x + side.eye_x).clamp(-1.0, 1.0);
        let gy = (c.gaze_y + side.eye_y).clamp(-1.0, 1.0);
        let iris = (ex + gx * 16.0, ey + 1.0 - gy * 11.0);
        b.e(iris, 11.5, 11.5);
        b.shape(Ink::Fill(IRIS), None, Some(eye));
        let pupil = 4.8 * (1.0 + 0.35 * side.pupil);
        b.e(iris, pupil, pupil);
        b.shape(Ink::Fill(PUPIL), None, Some(eye));
        b.e((iris.0 + 3.5, iris.1 - 4.0), 2.4, 2.4);
        b.shape(Ink::Fill(GLINT), None, Some(eye));
        // Crease above the lid, which the lid pushes up as it opens wide.
        b.m((inner.0 + s * 3.0, inner.1 - 9.0));
        b.q(
            through(
                (inner.0 + s * 3.0, inner.1 - 9.0),
                (ex, upper.min(open_top) - 9.0),
                (outer.0 + s * 2.0, outer.1 - 8.0),
            ),
            (outer.0 + s * 2.0, outer.1 - 8.0),
        );
        b.stroke(Rgba(LINE.0, LINE.1, LINE.2, 120), 1.6);
        b.m(inner);
        b.q(upper_c, outer);
        b.stroke(LASH, 3.0);
        b.m(outer);
        b.q(lower_c, inner);
        b.stroke(Rgba(LINE.0, LINE.1, LINE.2, 140), 1.2);
    }

    // Mouth.
    let avg = |f: fn(&Side) -> f32| (f(sides[0]) + f(sides[1])) / 2.0;
    let purse = avg(|s| (s.purse_u + s.purse_d) / 2.0);
    let funnel = avg(|s| (s.funnel_u + s.funnel_d) / 2.0);
    let together =
        avg(|s| ((s.together_u + s.together_d) / 2.0).max((s.press_u + s.press_d) / 2.0))
            .clamp(0.0, 1.0);
    let round = (purse + funnel).clamp(0.0, 1.0);
    let (mx, my) = (cx + c.mouth_x * 22.0, 356.0 - c.mouth_y * 12.0);
    let mut corners = [(0.0, 0.0); 2];
    for (k, (side, s)) in sided.into_iter().enumerate() {
        let width = 46.0 + side.stretch * 14.0 + side.corner_pull * 10.0 + side.sharp_pull * 5.0
            - ((side.purse_u + side.purse_d) / 2.0) * 20.0
            - ((side.funnel_u + side.funnel_d) / 2.0) * 13.0
            - ((side.tighten_u + side.tighten_d) / 2.0) * 4.0;
        let lift = side.corner_pull * 10.0 + side.sharp_pull * 5.0 + side.corner_y.max(0.0) * 10.0;
        let drop = side.corner_depress * 11.0 + (-side.corner_y).max(0.0) * 10.0;
        corners[k] = (
            mx + s * width.max(14.0) + side.corner_x * 10.0,
            my - lift + drop + jaw * 8.0,
        );
    }
    let [left, right] = corners;
    let raise = avg(|s| s.upper_raise);
    let depress = avg(|s| s.lower_depress);
    let gap = (jaw * 60.0 * (1.0 - 0.85 * together) + depress * 9.0 + funnel * 7.0).max(0.0);
    let upper_in = my - raise * 7.0 - funnel * 3.0 - 1.0;
    let lower_in = my + gap;
    let lower_x = mx + c.jaw_x * 12.0;
    let upper_out = upper_in - (9.0 + purse * 4.0 - avg(|s| s.roll_u.max(0.0)) * 5.0);
    let lower_out = lower_in + (12.0 + purse * 5.0 - avg(|s| s.roll_d.max(0.0)) * 6.0);
    let (u1, u2) = arc(left, right, upper_in, round);
    let (l1, l2) = arc(right, left, lower_in, round);
    // Lips: one shape from corner to corner over the upper outline (with a bow) and under the lower.
    let bow = (mx - 10.0, upper_out);
    let bow_r = (mx + 10.0, upper_out);
    b.m(left);
    b.c(
        (lerp(left.0, bow.0, 0.45), left.1 - 2.0),
        (bow.0 - 12.0, upper_out),
        bow,
    );
    b.q((mx, upper_out + 6.0), bow_r);
    b.c(
        (bow_r.0 + 12.0, upper_out),
        (lerp(right.0, bow_r.0, 0.45), right.1 - 2.0),
        right,
    );
    let (o1, o2) = arc(right, left, lower_out, round);
    b.c(
        (o1.0 + c.jaw_x * 6.0, o1.1),
        (o2.0 + c.jaw_x * 6.0, o2.1),
        left,
    );
    b.z();
    b.fill(LIPS);
    // The opening, and teeth and tongue inside it.
    b.m(left);
    b.c(u1, u2, right);
    b.c(
        (l1.0 + lower_x - mx, l1.1),
        (l2.0 + lower_x - mx, l2.1),
        left,
    );
    b.z();
    let mouth = b.fill(MOUTH);
    b.m((mx - 34.0, upper_in - 6.0));
    b.l((mx + 34.0, upper_in - 6.0));
    b.l((mx + 30.0, upper_in + 8.0));
    b.l((mx - 30.0, upper_in + 8.0));
    b.z();
    b.shape(Ink::Fill(TEETH), None, Some(mouth));
    b.e(
        (lower_x, lower_in - 2.0 - c.tongue_out.max(0.0) * 8.0),
        24.0,
        11.0,
    );
    b.shape(Ink::Fill(TONGUE), None, Some(mouth));
    b.m((lower_x - 28.0, lower_in + 4.0));
    b.l((lower_x + 28.0, lower_in + 4.0));
    b.l((lower_x + 26.0, lower_in - 6.0));
    b.l((lower_x - 26.0, lower_in - 6.0));
    b.z();
    b.shape(Ink::Fill(TEETH), None, Some(mouth));
    // The line where the lips meet, which carries a closed mouth.
    b.m(left);
    b.c(u1, u2, right);
    b.stroke(Rgba(MOUTH.0, MOUTH.1, MOUTH.2, 230), 2.2);
    // Dimples at the corners.
    for (k, (side, s)) in sided.into_iter().enumerate() {
        let p = corners[k];
        b.m((p.0 + s * 2.0, p.1 - 6.0));
        b.q((p.0 + s * 8.0, p.1), (p.0 + s * 2.0, p.1 + 6.0));
        b.shape(
            Ink::Stroke(LINE, 1.8),
            Some(0.3 + 0.7 * (side.dimple + side.corner_pull * 0.5).clamp(0.0, 1.0)),
            None,
        );
    }
    // Chin crease under the lower lip.
    b.m((lower_x - 16.0, lower_out + 12.0));
    b.q(
        (lower_x, lower_out + 17.0 + jaw * 4.0),
        (lower_x + 16.0, lower_out + 12.0),
    );
    b.stroke(Rgba(LINE.0, LINE.1, LINE.2, 90), 1.8);
    b
}

/// The face program (the same for every frame).
pub fn program() -> Program {
    let b = build(&Centre::default(), [&Side::default(), &Side::default()]);
    Program {
        vars: b.vars.len(),
        shapes: b.shapes,
    }
}

/// The face variables of one animation frame, for [`program`].
pub fn face_frame(frame: &Frame) -> Vec<f32> {
    let cols = &*COLUMNS;
    let centre = Centre::read(frame, &cols.centre);
    let left = Side::read(frame, &cols.left);
    let right = Side::read(frame, &cols.right);
    build(&centre, [&left, &right]).vars
}

fn skia_path(path: &[Seg], v: &[f32]) -> Option<tiny_skia::Path> {
    let g = |i: Var| v.get(usize::from(i)).copied().unwrap_or(0.0);
    let mut pb = PathBuilder::new();
    for seg in path {
        match *seg {
            Seg::M(x, y) => pb.move_to(g(x), g(y)),
            Seg::L(x, y) => pb.line_to(g(x), g(y)),
            Seg::Q(a, b, x, y) => pb.quad_to(g(a), g(b), g(x), g(y)),
            Seg::C(a, b, c, d, x, y) => pb.cubic_to(g(a), g(b), g(c), g(d), g(x), g(y)),
            Seg::Z => pb.close(),
            Seg::E(x, y, rx, ry) => {
                let (rx, ry) = (g(rx), g(ry));
                if let Some(r) = Rect::from_xywh(g(x) - rx, g(y) - ry, 2.0 * rx, 2.0 * ry) {
                    pb.push_oval(r);
                }
            }
        }
    }
    pb.finish()
}

fn paint_of(colour: Rgba, alpha: f32) -> Paint<'static> {
    let mut paint = Paint::default();
    let a = (f32::from(colour.3) * alpha.clamp(0.0, 1.0)).round() as u8;
    paint.set_color_rgba8(colour.0, colour.1, colour.2, a);
    paint.anti_alias = true;
    paint
}

/// Draw one frame of the program at `width` x `height` pixels (the design space scaled to fit the width).
/// Returns straight (not premultiplied) RGBA; every pixel is opaque.
pub fn render(program: &Program, vars: &[f32], width: u32, height: u32) -> Option<Vec<u8>> {
    let mut pixmap = Pixmap::new(width, height)?;
    pixmap.fill(tiny_skia::Color::from_rgba8(
        BACKGROUND.0,
        BACKGROUND.1,
        BACKGROUND.2,
        255,
    ));
    let scale = width as f32 / DESIGN_WIDTH;
    let transform = Transform::from_scale(scale, scale);
    let mut masks: Vec<Option<Mask>> = vec![None; program.shapes.len()];
    for (i, shape) in program.shapes.iter().enumerate() {
        let Some(path) = skia_path(&shape.path, vars) else {
            continue;
        };
        let alpha = shape
            .alpha
            .and_then(|a| vars.get(usize::from(a)).copied())
            .unwrap_or(1.0);
        // A clip whose shape drew nothing (a shut eye) hides what it clips.
        let mask = match shape.clip {
            Some(c) => match masks.get(c).and_then(Option::as_ref) {
                Some(m) => Some(m),
                None => continue,
            },
            None => None,
        };
        match shape.ink {
            Ink::Fill(colour) => {
                pixmap.fill_path(
                    &path,
                    &paint_of(colour, alpha),
                    FillRule::Winding,
                    transform,
                    mask,
                );
            }
            Ink::Stroke(colour, w) => {
                let stroke = Stroke {
                    width: w,
                    line_cap: LineCap::Round,
                    line_join: LineJoin::Round,
                    ..Stroke::default()
                };
                pixmap.stroke_path(&path, &paint_of(colour, alpha), &stroke, transform, mask);
            }
        }
        if program.shapes.iter().any(|s| s.clip == Some(i)) {
            let bounds = path.bounds();
            // Masks of paths without area (a shut eye) stay unset: nothing is drawn inside them.
            if bounds.width() * scale >= 0.5
                && bounds.height() * scale >= 0.5
                && let Some(mut m) = Mask::new(width, height)
            {
                m.fill_path(&path, FillRule::Winding, true, transform);
                masks[i] = Some(m);
            }
        }
    }
    Some(pixmap.take())
}
