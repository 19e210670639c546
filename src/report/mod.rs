//! What a run leaves behind: an MCAP recording of its messages, plots, and error images.

pub mod images;
pub mod plots;
pub mod recording;
