use clap::Parser;
use std::io::IsTerminal;

fn main() {
    let tuned = hnet::allocator::keep_freed_memory();
    let cli = hnet::cli::Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("HNET_LOG").unwrap_or_else(|_| cli.log_level().into()),
        )
        .with_writer(std::io::stderr)
        // Colours only on a terminal: a log redirected to a file or a pipe stays plain text.
        .with_ansi(std::io::stderr().is_terminal())
        .init();
    if !tuned {
        tracing::debug!("glibc refused the malloc settings of src/allocator.rs");
    }
    if let Err(err) = hnet::cli::run(cli) {
        eprintln!("error: {err:#}");
        std::process::exit(1);
    }
}
