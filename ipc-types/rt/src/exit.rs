//! The end of every Chiron binary's `main`: one way to report a fatal error and pick the exit
//! code, so that scripts and systemd see the same shape from each program.

use std::fmt::Display;
use std::process::ExitCode;

/// The exit of a binary whose `run` gave `result`: its own code on success; on an error,
/// `PROGRAM: error: …` on stderr (the whole cause chain: `{:#}`, which `anyhow` prints as
/// `outer: inner: …`) and exit code `error_code` (2 for the daemon and its tools, whose 1
/// means "refused"; 1 for the HALs).
pub fn exit_code<E: Display>(
    program: &str,
    result: Result<ExitCode, E>,
    error_code: u8,
) -> ExitCode {
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("{program}: error: {e:#}");
            ExitCode::from(error_code)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn success_keeps_the_programs_code_and_an_error_gets_the_given_one() {
        assert_eq!(
            exit_code::<String>("p", Ok(ExitCode::from(3)), 2),
            ExitCode::from(3)
        );
        assert_eq!(exit_code("p", Err("boom"), 2), ExitCode::from(2));
        assert_eq!(exit_code("p", Err("boom"), 1), ExitCode::FAILURE);
    }
}
