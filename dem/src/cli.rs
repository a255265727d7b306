//! What the project's binaries answer to bad command lines (shared by `dem`, `server` and
//! `worker`; no I/O here: the binary prints).

/// The answer to a command line that clap did not parse.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ArgsAnswer {
    /// `--help` or `--version`: print this text on standard output and exit 0.
    Print(String),
    /// A bad flag or value: print this one line on standard error and exit 2.
    Fail(String),
}

/// One line for a bad command line of `binary` ("binary: what is wrong (see binary --help)"),
/// or the help text when help or the version was asked for.
pub fn args_answer(binary: &str, e: &clap::Error) -> ArgsAnswer {
    use clap::error::ErrorKind;
    if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion) {
        return ArgsAnswer::Print(e.to_string());
    }
    let text = e.to_string();
    let line = text
        .lines()
        .find(|l| !l.trim().is_empty())
        .unwrap_or("bad arguments");
    ArgsAnswer::Fail(format!(
        "{binary}: {} (see {binary} --help)",
        line.trim_start_matches("error: ")
    ))
}
