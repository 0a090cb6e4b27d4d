//! Live: audio fed as it arrives, frames out as they become final ([`stream`]), and the network
//! sink that plays them to Unreal ([`live_link`]). Raw PCM from a socket or a pipe is read with
//! [`crate::audio::pcm`].

pub mod live_link;
pub mod stream;

pub use live_link::LiveLinkSender;
pub use stream::LiveStream;
