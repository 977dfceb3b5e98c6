//! `hnet params`: parameter counts of every variant beside the paper's Table 3.
use anyhow::Result;
use clap::Args;

#[derive(Args, Debug)]
pub struct ParamsArgs {
    /// Print JSON (one object per variant) instead of the table.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: ParamsArgs) -> Result<()> {
    let rows = crate::model::params::all_variants()?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        print!("{}", crate::model::params::table(&rows));
        println!("\nCounts are trainable parameters (BatchNorm running statistics excluded); see docs/architecture.md");
        println!("for how they are made up and why SE-SD differs from the paper's 30.7M.");
    }
    Ok(())
}
