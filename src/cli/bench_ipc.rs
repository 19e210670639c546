//! `vservo bench ipc`.
use clap::Args as ClapArgs;

#[derive(Debug, ClapArgs)]
pub struct Args {
    #[arg(long, default_value_t = 20_000)]
    pub samples: usize,
}

#[derive(Debug, ClapArgs)]
pub struct PeerArgs {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("not yet implemented")
}

pub fn peer(_args: PeerArgs) -> anyhow::Result<()> {
    anyhow::bail!("not yet implemented")
}
