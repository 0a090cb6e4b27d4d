//! The crate's one error type, [`Error`], and its [`Result`].

use std::path::PathBuf;

use thiserror::Error;

use crate::dataset::{AUDIO_DIR, CONTROLS_DIR};

/// Anything wrong with a dataset, one of its clips, or an evaluation run.
#[derive(Debug, Error)]
pub enum Error {
    /// A folder or manifest that cannot be read.
    #[error("cannot read {}: {source}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A folder without the reference layout's sub-folders, or a file that is not a CSV manifest.
    #[error(
        "{}: not a dataset ({problem}); give a folder with {AUDIO_DIR}/<name>.wav and \
         {CONTROLS_DIR}/<name>.txt, or a .csv manifest with the columns audio, controls, emotion",
        path.display()
    )]
    NotADataset { path: PathBuf, problem: String },
    /// A dataset with nothing in it.
    #[error("{}: no clips", path.display())]
    NoClips { path: PathBuf },
    /// A manifest row (or its header, line 1) that cannot be used.
    #[error("{}: line {line}: {problem}", path.display())]
    Manifest {
        path: PathBuf,
        line: usize,
        problem: String,
    },
    /// A curve file of performance data (or a take's columns) that cannot be used.
    #[error("{}: line {line}: {problem}", path.display())]
    Curves {
        path: PathBuf,
        line: usize,
        problem: String,
    },
    /// A Live Link Face take that cannot be read (the message names the file, line and column).
    #[error(transparent)]
    Take(emoface::formats::FormatError),
    /// A take without its audio beside it.
    #[error(
        "{}: no audio beside the take (looked for {stem} with the extensions {}); give the take's \
         audio file",
        take.display(),
        crate::lipsync::TAKE_AUDIO_EXTENSIONS.join(", ")
    )]
    TakeAudio { take: PathBuf, stem: String },
    /// Audio whose loudness envelope cannot be computed.
    #[error("{}: {source}", audio.display())]
    Envelope {
        audio: PathBuf,
        #[source]
        source: crate::lipsync::EnvelopeError,
    },
    /// Post-processing settings that cannot be used.
    #[error(transparent)]
    Post(#[from] emoface::post::PostError),
    /// A speech clip without its control file.
    #[error("{}: no control file {}", audio.display(), expected.display())]
    MissingControls { audio: PathBuf, expected: PathBuf },
    /// A control file without its speech clip.
    #[error("{}: no audio file {}", controls.display(), expected.display())]
    MissingAudio {
        controls: PathBuf,
        expected: PathBuf,
    },
    /// A clip name that does not start with an emotion's three letters.
    #[error(
        "{}: unknown emotion prefix {prefix:?}; clip names start with {}",
        file.display(),
        crate::dataset::prefix_list()
    )]
    UnknownEmotion { file: PathBuf, prefix: String },
    /// The speech clip cannot be decoded (the message names the file).
    #[error(transparent)]
    Audio(#[from] emoface::audio::AudioError),
    /// The control file cannot be read or parsed: wrong column counts, non-numbers, NaN (the message
    /// names the file, line and column).
    #[error(transparent)]
    Controls(#[from] emoface::formats::FormatError),
    /// A control file at another frame rate (CSV or JSON files of a manifest can say so).
    #[error("{}: {fps} frames a second; EmoFace controls are 60 a second", controls.display())]
    FrameRate { controls: PathBuf, fps: u32 },
    /// Labels and audio disagree on the length by more than one frame.
    #[error(
        "{}: {rows} frames, but {} ({duration_s:.3} s) gives {frames}; they may differ by one frame \
         at most",
        controls.display(),
        audio.display()
    )]
    FrameCount {
        controls: PathBuf,
        rows: usize,
        audio: PathBuf,
        frames: usize,
        duration_s: f64,
    },
    /// Evaluation of a dataset that has problems: `emoface dataset check` lists them.
    #[error("{}: {count} problem(s) in the dataset, the first: {first}", path.display())]
    Invalid {
        path: PathBuf,
        count: usize,
        first: String,
    },
    /// An engine failed on a clip.
    #[error("{}: the {engine} engine failed: {source}", audio.display())]
    Engine {
        audio: PathBuf,
        engine: String,
        #[source]
        source: emoface::engine::EngineError,
    },
    /// An engine gave fewer frames than the clip's labels have.
    #[error(
        "{}: the {engine} engine gave {predicted} frames for {labels} labelled frames",
        audio.display()
    )]
    EngineFrames {
        audio: PathBuf,
        engine: String,
        predicted: usize,
        labels: usize,
    },
    /// The network could not be built, loaded or run.
    #[error(transparent)]
    Neural(#[from] emoface_neural::NeuralError),
    /// The network failed on a clip.
    #[error("{}: {source}", audio.display())]
    Network {
        audio: PathBuf,
        #[source]
        source: emoface_neural::NeuralError,
    },
    /// A tensor operation of the training step failed.
    #[error("tensor computation failed: {0}")]
    Tensor(#[from] candle_core::Error),
    /// Training options that cannot be used together or make no sense.
    #[error("{0}")]
    Options(String),
    /// A file of a training run (checkpoint, state, metrics, plot) that cannot be written.
    #[error("cannot write {}: {source}", path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A readout of the weights-free engine that cannot be used.
    #[error(transparent)]
    Readout(#[from] emoface::engine::acoustic::readout::ReadoutError),
    /// A readout fit without a solution.
    #[error(transparent)]
    Ridge(#[from] crate::acoustic::RidgeError),
    /// A training state that cannot be resumed from.
    #[error("{}: {detail}", path.display())]
    State { path: PathBuf, detail: String },
}

impl From<emoface::manifest::ManifestError> for Error {
    fn from(e: emoface::manifest::ManifestError) -> Self {
        use emoface::manifest::ManifestError;
        match e {
            ManifestError::Read { path, source } => Error::Read { path, source },
            ManifestError::Line {
                path,
                line,
                problem,
            } => Error::Manifest {
                path,
                line,
                problem,
            },
        }
    }
}

impl Error {
    /// The line of the file the problem is on, where there is one (manifest rows, control files).
    pub fn line(&self) -> Option<usize> {
        match self {
            Error::Manifest { line, .. } => Some(*line),
            Error::Curves { line, .. } => Some(*line),
            Error::Controls(emoface::formats::FormatError::Parse { line, .. })
            | Error::Take(emoface::formats::FormatError::Parse { line, .. }) => Some(*line),
            _ => None,
        }
    }

    /// A short, stable name of the kind of problem, for reports and JSON.
    pub fn kind(&self) -> &'static str {
        match self {
            Error::Read { .. } => "read",
            Error::NotADataset { .. } => "not_a_dataset",
            Error::NoClips { .. } => "no_clips",
            Error::Manifest { .. } => "manifest",
            Error::Curves { .. } => "curves",
            Error::Take(_) => "take",
            Error::TakeAudio { .. } => "take_audio",
            Error::Envelope { .. } => "envelope",
            Error::Post(_) => "post",
            Error::MissingControls { .. } => "missing_controls",
            Error::MissingAudio { .. } => "missing_audio",
            Error::UnknownEmotion { .. } => "unknown_emotion",
            Error::Audio(_) => "audio",
            Error::Controls(_) => "controls",
            Error::FrameRate { .. } => "frame_rate",
            Error::FrameCount { .. } => "frame_count",
            Error::Invalid { .. } => "invalid",
            Error::Engine { .. } => "engine",
            Error::EngineFrames { .. } => "engine_frames",
            Error::Neural(_) => "neural",
            Error::Network { .. } => "network",
            Error::Tensor(_) => "tensor",
            Error::Options(_) => "options",
            Error::Write { .. } => "write",
            Error::State { .. } => "state",
            Error::Readout(_) => "readout",
            Error::Ridge(_) => "ridge",
        }
    }
}

/// Result with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
