//! `cli`: what the project's three binaries (`dem`, `server`, `worker`) answer to a command
//! line that clap did not parse: the help or version text on standard output and exit 0, or
//! one line naming the problem on standard error and exit 2.
//!
//! A crate of its own so that the physics library (`dem`) exposes nothing of clap and the
//! server and worker do not reach into `dem` for it: the `dem` binary, `server` and `worker`
//! all depend on this crate, and nothing else does.

use std::process::ExitCode;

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
    // clap's message is a first line, sometimes followed by indented detail (the missing
    // flags, a tip), then the usage and a pointer to --help: keep the message and its
    // detail, on one line.
    let text = e.to_string();
    let parts: Vec<&str> = text
        .lines()
        .take_while(|l| !l.starts_with("Usage:") && !l.starts_with("For more information"))
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect();
    let message = if parts.is_empty() {
        "bad arguments".to_string()
    } else {
        parts.join(" ")
    };
    ArgsAnswer::Fail(format!(
        "{binary}: {} (see {binary} --help)",
        message.trim_start_matches("error: ")
    ))
}

/// Parses the process's command line into `T`; on `--help`/`--version` prints the text and
/// returns `Err(ExitCode::SUCCESS)`, on a bad command line prints one line on standard
/// error and returns `Err(2)`: the caller returns that exit code from `main`.
pub fn parse<T: clap::Parser>(binary: &str) -> Result<T, ExitCode> {
    T::try_parse().map_err(|e| match args_answer(binary, &e) {
        ArgsAnswer::Print(text) => {
            print!("{text}");
            ExitCode::SUCCESS
        }
        ArgsAnswer::Fail(line) => {
            eprintln!("{line}");
            ExitCode::from(2)
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser, Debug)]
    #[command(name = "demo", version)]
    struct Demo {
        #[arg(long)]
        count: u32,
    }

    #[test]
    fn a_bad_value_is_one_line_naming_the_flag_and_the_help() {
        let e = Demo::try_parse_from(["demo", "--count", "x"]).unwrap_err();
        let ArgsAnswer::Fail(line) = args_answer("demo", &e) else {
            panic!("a bad value is a failure");
        };
        assert!(!line.contains('\n'), "{line}");
        assert!(
            line.starts_with("demo: ") && line.contains("--count"),
            "{line}"
        );
        assert!(line.ends_with("(see demo --help)"), "{line}");
    }

    #[test]
    fn a_missing_flag_is_named_on_the_one_line() {
        let e = Demo::try_parse_from(["demo"]).unwrap_err();
        let ArgsAnswer::Fail(line) = args_answer("demo", &e) else {
            panic!("a missing flag is a failure");
        };
        assert!(!line.contains('\n'), "{line}");
        assert!(
            line.contains("required") && line.contains("--count"),
            "{line}"
        );
        assert!(!line.contains("Usage"), "{line}");
    }

    #[test]
    fn help_and_version_are_printed_whole() {
        for flag in ["--help", "--version"] {
            let e = Demo::try_parse_from(["demo", flag]).unwrap_err();
            assert!(
                matches!(args_answer("demo", &e), ArgsAnswer::Print(t) if !t.is_empty()),
                "{flag}"
            );
        }
    }
}
