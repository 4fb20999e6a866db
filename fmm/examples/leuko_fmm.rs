//! Stand-alone `leuko fmm` for measurements: same arguments as the main binary's subcommand.
use clap::Parser;

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    args: leuko_fmm::cli::FmmArgs,
}

fn main() {
    let cli = Cli::parse();
    match leuko_fmm::cli::run(&cli.args) {
        Ok(line) => println!("{line}"),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(2);
        }
    }
}
