//! The post-processing switches shared by `emoface animate` and `emoface post`.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use emoface::post::{BlinkSettings, GazeSettings, PostSettings, SavgolSettings};

/// Post-processing: the paper's Savitzky-Golay smoothing, log-normal blinks and gaze. Flags override a
/// --post-settings file, which overrides the defaults.
#[derive(Args, Debug)]
#[command(next_help_heading = "Post-processing")]
pub struct PostArgs {
    /// JSON settings file, e.g. written by `emoface blink fit`: {"blink": {"mu": 3.5, "sigma": 0.5}}.
    #[arg(long, value_name = "FILE")]
    pub post_settings: Option<PathBuf>,
    /// Seed of the blink and gaze generators; the same seed gives the same animation.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Skip Savitzky-Golay smoothing.
    #[arg(long)]
    pub no_smooth: bool,
    /// Add no blinks.
    #[arg(long)]
    pub no_blink: bool,
    /// Add no gaze movements.
    #[arg(long)]
    pub no_gaze: bool,
    /// Smoothing window in frames (odd) [default: 15].
    #[arg(long, value_name = "FRAMES")]
    pub smooth_window: Option<usize>,
    /// Smoothing polynomial order [default: 3].
    #[arg(long, value_name = "ORDER")]
    pub smooth_order: Option<usize>,
    /// Log-normal mu of blinks per minute [default: 3.518].
    #[arg(long, value_name = "MU", allow_negative_numbers = true)]
    pub blink_mu: Option<f64>,
    /// Log-normal sigma of blinks per minute [default: 0.532].
    #[arg(long, value_name = "SIGMA", allow_negative_numbers = true)]
    pub blink_sigma: Option<f64>,
    /// Lowest blink rate, blinks per minute [default: 15].
    #[arg(long, value_name = "RATE", allow_negative_numbers = true)]
    pub blink_min_rate: Option<f64>,
    /// Highest blink rate, blinks per minute [default: 100].
    #[arg(long, value_name = "RATE", allow_negative_numbers = true)]
    pub blink_max_rate: Option<f64>,
    /// Fewest frames between gaze moves [default: 25].
    #[arg(long, value_name = "FRAMES")]
    pub gaze_min_interval: Option<usize>,
    /// Most frames between gaze moves [default: 45].
    #[arg(long, value_name = "FRAMES")]
    pub gaze_max_interval: Option<usize>,
    /// Frames a gaze move takes [default: 5].
    #[arg(long, value_name = "FRAMES")]
    pub gaze_move_frames: Option<usize>,
    /// Probability that a move returns to the centre [default: 0.4].
    #[arg(long, value_name = "P", allow_negative_numbers = true)]
    pub gaze_centre_probability: Option<f64>,
    /// Smallest gaze radius off centre [default: 0.1].
    #[arg(long, value_name = "R", allow_negative_numbers = true)]
    pub gaze_min_radius: Option<f64>,
    /// Largest gaze radius off centre [default: 0.2].
    #[arg(long, value_name = "R", allow_negative_numbers = true)]
    pub gaze_max_radius: Option<f64>,
}

fn set<T: Copy>(slot: &mut T, value: Option<T>) {
    if let Some(v) = value {
        *slot = v;
    }
}

impl PostArgs {
    /// The settings these flags ask for, validated.
    pub fn settings(&self) -> Result<PostSettings> {
        let mut s = match &self.post_settings {
            Some(path) => PostSettings::from_json_file(path)?,
            None => PostSettings::default(),
        };
        set(&mut s.seed, self.seed);
        if self.no_smooth {
            s.smooth = None;
        } else if self.smooth_window.is_some() || self.smooth_order.is_some() {
            let smooth = s.smooth.get_or_insert_with(SavgolSettings::default);
            set(&mut smooth.window, self.smooth_window);
            set(&mut smooth.order, self.smooth_order);
        }
        if self.no_blink {
            s.blink = None;
        } else if [
            self.blink_mu,
            self.blink_sigma,
            self.blink_min_rate,
            self.blink_max_rate,
        ]
        .iter()
        .any(Option::is_some)
        {
            let blink = s.blink.get_or_insert_with(BlinkSettings::default);
            set(&mut blink.mu, self.blink_mu);
            set(&mut blink.sigma, self.blink_sigma);
            set(&mut blink.min_rate, self.blink_min_rate);
            set(&mut blink.max_rate, self.blink_max_rate);
        }
        if self.no_gaze {
            s.gaze = None;
        } else if self.gaze_min_interval.is_some()
            || self.gaze_max_interval.is_some()
            || self.gaze_move_frames.is_some()
            || self.gaze_centre_probability.is_some()
            || self.gaze_min_radius.is_some()
            || self.gaze_max_radius.is_some()
        {
            let gaze = s.gaze.get_or_insert_with(GazeSettings::default);
            set(&mut gaze.min_interval, self.gaze_min_interval);
            set(&mut gaze.max_interval, self.gaze_max_interval);
            set(&mut gaze.move_frames, self.gaze_move_frames);
            set(&mut gaze.centre_probability, self.gaze_centre_probability);
            set(&mut gaze.min_radius, self.gaze_min_radius);
            set(&mut gaze.max_radius, self.gaze_max_radius);
        }
        s.validate()?;
        Ok(s)
    }
}
