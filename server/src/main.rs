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
            // clap's message is several lines: the error (a missing argument's names on the
            // lines after the first), then a blank line, usage and hints. Keep the error, on
            // one line.
            let msg = e.to_string();
            let head: Vec<&str> = msg
                .lines()
                .take_while(|l| !l.trim().is_empty() && !l.starts_with("Usage:"))
                .map(str::trim)
                .collect();
            let line = if head.is_empty() {
                "error: bad arguments".to_owned()
            } else {
                head.join(" ")
            };
            eprintln!("{line} (see carpal --help)");
            std::process::exit(2);
        }
    };
    if let Err(e) = carpal_server::cli::run(cli) {
        eprintln!("error: {e}");
        std::process::exit(2);
    }
}
