//! `isorl`: the command line (the commands live in the library, lib.rs).

use clap::Parser;

fn main() {
    // A reader that closes the pipe early (`isorl study status DIR --json | head`) ends the
    // process as it does for any Unix tool, instead of a panic on the next print.
    #[cfg(unix)]
    // SAFETY: setting a signal's disposition to its default before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = isorl::Cli::parse();
    if let Err(e) = isorl::execute(cli) {
        eprintln!("error: {}", isorl_lab::output::printable(&format!("{e:#}")));
        std::process::exit(1);
    }
}
