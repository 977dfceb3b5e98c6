//! `hnet params`: parameter counts of every variant beside the paper's Table 3.
use anyhow::Result;
use clap::Args;

#[derive(Args, Debug)]
pub struct ParamsArgs {
    #[command(flatten)]
    pub json: super::JsonArg,
}

pub fn run(args: ParamsArgs) -> Result<()> {
    let rows = crate::model::params::all_variants()?;
    if let Some(out) = &args.json.json {
        out.write(&rows)?; // one object per variant
    }
    if !args.json.json.as_ref().is_some_and(|o| o.replaces_text()) {
        print!("{}", crate::model::params::table(&rows));
        println!("\nCounts are trainable parameters (BatchNorm running statistics excluded); see docs/architecture.md");
        println!("for how they are made up and why SE-SD differs from the paper's 30.7M.");
    }
    Ok(())
}
