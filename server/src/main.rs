//! `carpal`: the command-line entry point. Every failure ends with one line on stderr,
//! `error: …`, and exit status 2; nothing panics on bad input.

use clap::Parser;
use clap::error::ErrorKind;

fn main() {
    let cli = match carpal_server::cli::Cli::try_parse() {
        Ok(c) => c,
        Err(e) if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion) => {
            e.exit()
        }
        Err(e) if e.kind() == ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => e.exit(),
        Err(e) => {
            // clap's message is several lines (usage, hints); keep the first, which says it all.
            let msg = e.to_string();
            let first = msg.lines().next().unwrap_or("error: bad arguments");
            eprintln!("{first} (see carpal --help)");
            std::process::exit(2);
        }
    };
    if let Err(e) = carpal_server::cli::run(cli) {
        eprintln!("error: {e}");
        std::process::exit(2);
    }
}
