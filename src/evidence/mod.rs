//! The evidence set of `docs/results.md`.

pub mod cli;

#[derive(clap::Args, Debug)]
pub struct EvidenceArgs {}

pub fn evidence(_a: EvidenceArgs) -> anyhow::Result<()> {
    Ok(())
}
