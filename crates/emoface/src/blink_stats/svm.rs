//! The paper's closed-eye classifier: a linear SVM over the EARs of a 7-frame window (frames t-3..t+3)
//! that says whether frame t is closed.
//!
//! Training solves the C-SVC dual with the SMO solver of libsvm, which scikit-learn's
//! `SVC(kernel="linear")` wraps: second-order working-set selection, shrinking, stopping tolerance
//! 1e-3, kernel rows stored as `f32` as libsvm's cache does, open windows first as libsvm's +1 class.
//! Following it step by step gives scikit-learn's coefficients (to 1e-14 on the paper's data), not
//! just a solution of the same problem: at tolerance 1e-3 solvers stop short of the exact optimum,
//! each where its own path gets there (linfa-svm, for one, ends 3e-3 from scikit-learn's).
//!
//! The model file is small JSON, `decision = coef . window + intercept`, closed when `decision >= 0`:
//!
//! ```json
//! {"kind": "emoface-blink-svm", "window": 7, "coef": [-0.56, -2.22, ...], "intercept": 2.77,
//!  "c": 0.8, "training_accuracy": 0.93, "open_windows": 453, "closed_windows": 150}
//! ```

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{BlinkStatsError, Result, parse_number, read_text};

/// Frames in a classifier window.
pub const WINDOW: usize = 7;
/// Frames on each side of the classified frame.
pub const HALF_WINDOW: usize = WINDOW / 2;

/// EARs of frames t-3..t+3.
pub type EarWindow = [f64; WINDOW];

/// `kind` of a model file.
const MODEL_KIND: &str = "emoface-blink-svm";

/// libsvm's stand-in for a non-positive curvature.
const TAU: f64 = 1e-12;

/// A trained linear decision function.
#[derive(Clone, Debug, PartialEq)]
pub struct LinearSvm {
    pub coef: [f64; WINDOW],
    pub intercept: f64,
}

impl LinearSvm {
    /// Signed score: positive for closed eyes (scikit-learn's `decision_function` with closed as
    /// class 1).
    pub fn decision(&self, window: &EarWindow) -> f64 {
        self.coef
            .iter()
            .zip(window)
            .map(|(c, x)| c * x)
            .sum::<f64>()
            + self.intercept
    }

    /// Whether the window's middle frame is closed. A score of exactly 0 is closed, as libsvm decides.
    pub fn is_closed(&self, window: &EarWindow) -> bool {
        self.decision(window) >= 0.0
    }

    /// Share of windows classified as labelled.
    pub fn accuracy(&self, open: &[EarWindow], closed: &[EarWindow]) -> f64 {
        let right = open.iter().filter(|w| !self.is_closed(w)).count()
            + closed.iter().filter(|w| self.is_closed(w)).count();
        right as f64 / (open.len() + closed.len()) as f64
    }
}

/// Training settings, scikit-learn's names and the paper's values.
#[derive(Clone, Debug, PartialEq)]
pub struct SvmParams {
    /// Penalty of margin violations (`C`); the paper uses 0.8.
    pub c: f64,
    /// Stopping tolerance on the maximal violating pair (`tol`, libsvm's `eps`).
    pub tol: f64,
    /// libsvm's shrinking heuristic: it changes the path, so it is on to follow scikit-learn's.
    pub shrinking: bool,
}

impl Default for SvmParams {
    fn default() -> Self {
        Self {
            c: 0.8,
            tol: 1e-3,
            shrinking: true,
        }
    }
}

/// How training went.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainReport {
    /// SMO iterations (scikit-learn's `n_iter_`).
    pub iterations: usize,
    /// Windows with a non-zero dual coefficient: `[open, closed]` (scikit-learn's `n_support_`).
    pub support_vectors: [usize; 2],
    /// False when the iteration limit stopped the solver before the tolerance was met.
    pub converged: bool,
}

/// A model file: the decision function and how it was made.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SvmModel {
    /// Always `"emoface-blink-svm"`: tells the file from other JSON.
    pub kind: String,
    /// Frames per window, always [`WINDOW`].
    pub window: usize,
    /// Weights of the window's EARs, frame t-3 first.
    pub coef: [f64; WINDOW],
    pub intercept: f64,
    pub c: f64,
    /// Accuracy on the training windows.
    pub training_accuracy: f64,
    pub open_windows: usize,
    pub closed_windows: usize,
}

impl SvmModel {
    /// The decision function.
    pub fn svm(&self) -> LinearSvm {
        LinearSvm {
            coef: self.coef,
            intercept: self.intercept,
        }
    }

    /// Read and check a model file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = read_text(path)?;
        let model: Self = serde_json::from_str(&text).map_err(|e| {
            // serde_json's message ends with the place, which the error names already.
            let message = e.to_string();
            let message = message
                .rfind(" at line ")
                .map_or(message.as_str(), |i| &message[..i]);
            BlinkStatsError::Parse {
                path: path.to_path_buf(),
                line: e.line(),
                column: Some(e.column()),
                problem: format!("not a blink SVM model file: {message}"),
            }
        })?;
        let invalid = |problem: String| BlinkStatsError::Invalid {
            path: path.to_path_buf(),
            problem,
        };
        if model.kind != MODEL_KIND {
            return Err(invalid(format!(
                "kind is '{}', expected '{MODEL_KIND}'",
                model.kind
            )));
        }
        if model.window != WINDOW {
            return Err(invalid(format!(
                "window is {}, only {WINDOW}-frame windows are supported",
                model.window
            )));
        }
        if !model.coef.iter().all(|c| c.is_finite()) || !model.intercept.is_finite() {
            return Err(invalid("coef and intercept must be finite numbers".into()));
        }
        Ok(model)
    }

    /// Write the model file atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        // Plain numbers and strings: serialising cannot fail.
        let json = serde_json::to_string_pretty(self).unwrap_or_default();
        crate::output::formats::write_atomically(path, format!("{json}\n").as_bytes())?;
        Ok(())
    }
}

/// Read a file of labelled windows: one bracketed list of 7 EARs a line, `[0.28, 0.14, ...]` (brackets
/// optional); blank lines and lines starting with `#` are skipped.
pub fn read_windows(path: &Path) -> Result<Vec<EarWindow>> {
    parse_windows(&read_text(path)?, path)
}

/// Parse window text; `path` only names the source in errors.
pub fn parse_windows(text: &str, path: &Path) -> Result<Vec<EarWindow>> {
    let mut windows = Vec::new();
    for (index, raw) in text.lines().enumerate() {
        let line = index + 1;
        let t = raw.trim();
        if t.is_empty() || t.starts_with('#') {
            continue;
        }
        let error = |column, problem: String| BlinkStatsError::Parse {
            path: path.to_path_buf(),
            line,
            column,
            problem,
        };
        let inner = match (t.strip_prefix('['), t.ends_with(']')) {
            (Some(rest), true) => &rest[..rest.len() - 1],
            (None, false) => t,
            _ => return Err(error(None, "unbalanced brackets".into())),
        };
        let fields: Vec<&str> = inner.split(',').collect();
        if fields.len() != WINDOW {
            return Err(error(
                None,
                format!(
                    "expected {WINDOW} EAR values (frames t-3..t+3), found {}",
                    fields.len()
                ),
            ));
        }
        let mut window = [0.0; WINDOW];
        for (k, field) in fields.iter().enumerate() {
            let v = parse_number(field, path, line, k + 1, "EAR")?;
            if !v.is_finite() {
                return Err(error(Some(k + 1), format!("EAR must be finite, found {v}")));
            }
            window[k] = v;
        }
        windows.push(window);
    }
    if windows.is_empty() {
        return Err(BlinkStatsError::Invalid {
            path: path.to_path_buf(),
            problem: "empty file: no EAR windows".into(),
        });
    }
    Ok(windows)
}

/// Train on labelled windows as scikit-learn's `SVC(kernel="linear", C=params.c, tol=params.tol)`
/// does with open as class 0 and closed as class 1.
pub fn train(
    open: &[EarWindow],
    closed: &[EarWindow],
    params: &SvmParams,
) -> Result<(SvmModel, TrainReport)> {
    if open.is_empty() || closed.is_empty() {
        return Err(BlinkStatsError::Input(format!(
            "training needs both open and closed windows, got {} open and {} closed",
            open.len(),
            closed.len()
        )));
    }
    if !(params.c.is_finite() && params.c > 0.0) {
        return Err(BlinkStatsError::Input(format!(
            "C must be a positive number, got {}",
            params.c
        )));
    }
    if !(params.tol.is_finite() && params.tol > 0.0) {
        return Err(BlinkStatsError::Input(format!(
            "the tolerance must be a positive number, got {}",
            params.tol
        )));
    }
    if let Some(w) = open
        .iter()
        .chain(closed)
        .find(|w| !w.iter().all(|v| v.is_finite()))
    {
        return Err(BlinkStatsError::Input(format!(
            "training windows must be finite, got {w:?}"
        )));
    }

    // libsvm's order: the first class (open) is +1 and comes first.
    let x: Vec<&EarWindow> = open.iter().chain(closed).collect();
    let y: Vec<f64> = (0..x.len())
        .map(|i| if i < open.len() { 1.0 } else { -1.0 })
        .collect();
    let solution = Solver::new(x.clone(), y.clone(), params).solve();

    // scikit-learn's coef_ is minus libsvm's sum of alpha_i y_i x_i (it flips the sign for two classes
    // so that positive means class 1); its intercept_ is libsvm's rho.
    let mut coef = [0.0; WINDOW];
    let mut support_vectors = [0; 2];
    for ((xi, &yi), &ai) in x.iter().zip(&y).zip(&solution.alpha) {
        if ai > 0.0 {
            support_vectors[usize::from(yi < 0.0)] += 1;
            let dual = -(ai * yi);
            for (c, v) in coef.iter_mut().zip(xi.iter()) {
                *c += dual * v;
            }
        }
    }
    let svm = LinearSvm {
        coef,
        intercept: solution.rho,
    };
    let model = SvmModel {
        kind: MODEL_KIND.into(),
        window: WINDOW,
        coef,
        intercept: solution.rho,
        training_accuracy: svm.accuracy(open, closed),
        c: params.c,
        open_windows: open.len(),
        closed_windows: closed.len(),
    };
    let report = TrainReport {
        iterations: solution.iterations,
        support_vectors,
        converged: solution.converged,
    };
    Ok((model, report))
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Bound {
    Lower,
    Upper,
    Free,
}

struct Solution {
    /// Dual variables in the order the data were given.
    alpha: Vec<f64>,
    rho: f64,
    iterations: usize,
    converged: bool,
}

fn dot(a: &EarWindow, b: &EarWindow) -> f64 {
    let mut sum = 0.0;
    for (u, v) in a.iter().zip(b) {
        sum += u * v;
    }
    sum
}

/// libsvm's `Solver` for `min 1/2 a'Qa - e'a, y'a = 0, 0 <= a_i <= C` with `Q_ij = y_i y_j x_i.x_j`.
/// Shrinking permutes the variables; `active_set` maps positions back to the input order.
struct Solver<'a> {
    x: Vec<&'a EarWindow>,
    y: Vec<f64>,
    alpha: Vec<f64>,
    status: Vec<Bound>,
    /// Gradient of the objective.
    grad: Vec<f64>,
    /// Gradient part due to variables at the upper bound, kept for unshrinking.
    grad_bar: Vec<f64>,
    /// Diagonal of Q.
    qd: Vec<f64>,
    active_set: Vec<usize>,
    active_size: usize,
    c: f64,
    eps: f64,
    shrinking: bool,
    unshrink: bool,
}

impl<'a> Solver<'a> {
    fn new(x: Vec<&'a EarWindow>, y: Vec<f64>, params: &SvmParams) -> Self {
        let l = x.len();
        Self {
            qd: x.iter().map(|xi| dot(xi, xi)).collect(),
            x,
            y,
            alpha: vec![0.0; l],
            status: vec![Bound::Lower; l],
            // Every alpha starts at 0, so the gradient is the linear term, -1.
            grad: vec![-1.0; l],
            grad_bar: vec![0.0; l],
            active_set: (0..l).collect(),
            active_size: l,
            c: params.c,
            eps: params.tol,
            shrinking: params.shrinking,
            unshrink: false,
        }
    }

    /// Row `i` of Q over columns `0..len`, rounded to `f32` as libsvm's kernel cache stores it.
    fn q_row(&self, i: usize, len: usize) -> Vec<f32> {
        (0..len)
            .map(|j| (self.y[i] * self.y[j] * dot(self.x[i], self.x[j])) as f32)
            .collect()
    }

    fn bound_of(&self, alpha: f64) -> Bound {
        if alpha >= self.c {
            Bound::Upper
        } else if alpha <= 0.0 {
            Bound::Lower
        } else {
            Bound::Free
        }
    }

    fn is_upper(&self, i: usize) -> bool {
        self.status[i] == Bound::Upper
    }

    fn is_lower(&self, i: usize) -> bool {
        self.status[i] == Bound::Lower
    }

    fn solve(mut self) -> Solution {
        let l = self.x.len();
        let max_iter = 10_000_000usize.max(l.saturating_mul(100));
        let mut iterations = 0;
        let mut counter = l.min(1000) + 1;
        let converged = loop {
            if iterations >= max_iter {
                break false;
            }
            counter -= 1;
            if counter == 0 {
                counter = l.min(1000);
                if self.shrinking {
                    self.do_shrinking();
                }
            }
            let (i, j) = match self.select_working_set() {
                Some(pair) => pair,
                None => {
                    // Optimal on the active set: check again on all variables.
                    self.reconstruct_gradient();
                    self.active_size = l;
                    match self.select_working_set() {
                        Some(pair) => {
                            counter = 1;
                            pair
                        }
                        None => break true,
                    }
                }
            };
            iterations += 1;
            self.update_pair(i, j);
        };
        if self.active_size < l {
            self.reconstruct_gradient();
            self.active_size = l;
        }
        let rho = self.calculate_rho();
        let mut alpha = vec![0.0; l];
        for (k, &original) in self.active_set.iter().enumerate() {
            alpha[original] = self.alpha[k];
        }
        Solution {
            alpha,
            rho,
            iterations,
            converged,
        }
    }

    /// One SMO step on the pair (i, j), clipped to the box, then the gradient updates.
    fn update_pair(&mut self, i: usize, j: usize) {
        let l = self.x.len();
        let active = self.active_size;
        let q_i = self.q_row(i, active);
        let q_j = self.q_row(j, active);
        let c = self.c;
        let (old_i, old_j) = (self.alpha[i], self.alpha[j]);
        let (mut ai, mut aj) = (old_i, old_j);
        if self.y[i] != self.y[j] {
            let mut quad = self.qd[i] + self.qd[j] + 2.0 * f64::from(q_i[j]);
            if quad <= 0.0 {
                quad = TAU;
            }
            let delta = (-self.grad[i] - self.grad[j]) / quad;
            let diff = ai - aj;
            ai += delta;
            aj += delta;
            if diff > 0.0 {
                if aj < 0.0 {
                    aj = 0.0;
                    ai = diff;
                }
            } else if ai < 0.0 {
                ai = 0.0;
                aj = -diff;
            }
            // Both bounds are C: libsvm's `diff > C_i - C_j` is `diff > 0`.
            if diff > 0.0 {
                if ai > c {
                    ai = c;
                    aj = c - diff;
                }
            } else if aj > c {
                aj = c;
                ai = c + diff;
            }
        } else {
            let mut quad = self.qd[i] + self.qd[j] - 2.0 * f64::from(q_i[j]);
            if quad <= 0.0 {
                quad = TAU;
            }
            let delta = (self.grad[i] - self.grad[j]) / quad;
            let sum = ai + aj;
            ai -= delta;
            aj += delta;
            if sum > c {
                if ai > c {
                    ai = c;
                    aj = sum - c;
                }
            } else if aj < 0.0 {
                aj = 0.0;
                ai = sum;
            }
            if sum > c {
                if aj > c {
                    aj = c;
                    ai = sum - c;
                }
            } else if ai < 0.0 {
                ai = 0.0;
                aj = sum;
            }
        }
        self.alpha[i] = ai;
        self.alpha[j] = aj;

        let (d_i, d_j) = (ai - old_i, aj - old_j);
        for k in 0..active {
            self.grad[k] += f64::from(q_i[k]) * d_i + f64::from(q_j[k]) * d_j;
        }

        for (k, new_alpha) in [(i, ai), (j, aj)] {
            let was_upper = self.is_upper(k);
            self.status[k] = self.bound_of(new_alpha);
            if was_upper != self.is_upper(k) {
                let row = self.q_row(k, l);
                let step = if was_upper { -c } else { c };
                for (g, q) in self.grad_bar.iter_mut().zip(&row) {
                    *g += step * f64::from(*q);
                }
            }
        }
    }

    /// libsvm's second-order working-set selection (Fan, Chen and Lin, 2005); `None` when the
    /// maximal violation is below the tolerance.
    fn select_working_set(&self) -> Option<(usize, usize)> {
        let mut gmax = f64::NEG_INFINITY;
        let mut gmax2 = f64::NEG_INFINITY;
        let mut gmax_idx = None;
        for t in 0..self.active_size {
            if self.y[t] > 0.0 {
                if !self.is_upper(t) && -self.grad[t] >= gmax {
                    gmax = -self.grad[t];
                    gmax_idx = Some(t);
                }
            } else if !self.is_lower(t) && self.grad[t] >= gmax {
                gmax = self.grad[t];
                gmax_idx = Some(t);
            }
        }
        let i = gmax_idx?;
        let q_i = self.q_row(i, self.active_size);
        let mut gmin_idx = None;
        let mut obj_diff_min = f64::INFINITY;
        for (j, &q_ij) in q_i.iter().enumerate() {
            let (grad_diff, quad) = if self.y[j] > 0.0 {
                if self.is_lower(j) {
                    continue;
                }
                gmax2 = gmax2.max(self.grad[j]);
                (
                    gmax + self.grad[j],
                    self.qd[i] + self.qd[j] - 2.0 * self.y[i] * f64::from(q_ij),
                )
            } else {
                if self.is_upper(j) {
                    continue;
                }
                gmax2 = gmax2.max(-self.grad[j]);
                (
                    gmax - self.grad[j],
                    self.qd[i] + self.qd[j] + 2.0 * self.y[i] * f64::from(q_ij),
                )
            };
            if grad_diff > 0.0 {
                let obj_diff = -(grad_diff * grad_diff) / if quad > 0.0 { quad } else { TAU };
                if obj_diff <= obj_diff_min {
                    gmin_idx = Some(j);
                    obj_diff_min = obj_diff;
                }
            }
        }
        if gmax + gmax2 < self.eps {
            return None;
        }
        gmin_idx.map(|j| (i, j))
    }

    fn be_shrunk(&self, i: usize, gmax1: f64, gmax2: f64) -> bool {
        let positive = self.y[i] > 0.0;
        if self.is_upper(i) {
            -self.grad[i] > if positive { gmax1 } else { gmax2 }
        } else if self.is_lower(i) {
            self.grad[i] > if positive { gmax2 } else { gmax1 }
        } else {
            false
        }
    }

    /// Take variables that will likely stay at their bounds out of the active set.
    fn do_shrinking(&mut self) {
        let mut gmax1 = f64::NEG_INFINITY;
        let mut gmax2 = f64::NEG_INFINITY;
        // gmax1: largest violation among variables that can move up, gmax2: among those that can move
        // down (libsvm's -y_i grad_i over I_up and y_i grad_i over I_low).
        for i in 0..self.active_size {
            let g = self.grad[i];
            let (not_upper, not_lower) = (!self.is_upper(i), !self.is_lower(i));
            if self.y[i] > 0.0 {
                if not_upper && -g >= gmax1 {
                    gmax1 = -g;
                }
                if not_lower && g >= gmax2 {
                    gmax2 = g;
                }
            } else {
                if not_upper && -g >= gmax2 {
                    gmax2 = -g;
                }
                if not_lower && g >= gmax1 {
                    gmax1 = g;
                }
            }
        }
        if !self.unshrink && gmax1 + gmax2 <= self.eps * 10.0 {
            self.unshrink = true;
            self.reconstruct_gradient();
            self.active_size = self.x.len();
        }
        let mut i = 0;
        while i < self.active_size {
            if self.be_shrunk(i, gmax1, gmax2) {
                self.active_size -= 1;
                while self.active_size > i {
                    if !self.be_shrunk(self.active_size, gmax1, gmax2) {
                        self.swap(i, self.active_size);
                        break;
                    }
                    self.active_size -= 1;
                }
            }
            i += 1;
        }
    }

    fn swap(&mut self, i: usize, j: usize) {
        self.x.swap(i, j);
        self.y.swap(i, j);
        self.alpha.swap(i, j);
        self.status.swap(i, j);
        self.grad.swap(i, j);
        self.grad_bar.swap(i, j);
        self.qd.swap(i, j);
        self.active_set.swap(i, j);
    }

    /// Recompute the gradient of the inactive variables from `grad_bar` and the free variables.
    fn reconstruct_gradient(&mut self) {
        let l = self.x.len();
        let active = self.active_size;
        if active == l {
            return;
        }
        for j in active..l {
            self.grad[j] = self.grad_bar[j] - 1.0;
        }
        let free: Vec<usize> = (0..active)
            .filter(|&j| self.status[j] == Bound::Free)
            .collect();
        // libsvm's choice of loop order: whichever touches fewer kernel entries.
        if free.len() * l > 2 * active * (l - active) {
            for i in active..l {
                let row = self.q_row(i, active);
                for &j in &free {
                    self.grad[i] += self.alpha[j] * f64::from(row[j]);
                }
            }
        } else {
            for &i in &free {
                let row = self.q_row(i, l);
                let alpha_i = self.alpha[i];
                for (g, &q) in self.grad[active..].iter_mut().zip(&row[active..]) {
                    *g += alpha_i * f64::from(q);
                }
            }
        }
    }

    /// The threshold: the mean of `y_i grad_i` over free variables, else the middle of its feasible
    /// range.
    fn calculate_rho(&self) -> f64 {
        let mut ub = f64::INFINITY;
        let mut lb = f64::NEG_INFINITY;
        let mut sum_free = 0.0;
        let mut nr_free = 0usize;
        for i in 0..self.active_size {
            let yg = self.y[i] * self.grad[i];
            let positive = self.y[i] > 0.0;
            match self.status[i] {
                Bound::Upper if positive => lb = lb.max(yg),
                Bound::Upper => ub = ub.min(yg),
                Bound::Lower if positive => ub = ub.min(yg),
                Bound::Lower => lb = lb.max(yg),
                Bound::Free => {
                    nr_free += 1;
                    sum_free += yg;
                }
            }
        }
        if nr_free > 0 {
            sum_free / nr_free as f64
        } else {
            (ub + lb) / 2.0
        }
    }
}
