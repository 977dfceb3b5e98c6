use clap::Parser;

fn main() {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_env("HNET_LOG").unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .init();
    let cli = hnet::cli::Cli::parse();
    if let Err(err) = hnet::cli::run(cli) {
        eprintln!("error: {err:#}");
        std::process::exit(1);
    }
}
