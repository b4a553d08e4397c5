//! What every command ends with, and the one place that turns it into an exit code.
//!
//! Exit codes of `supervisor`: 0 success, 1 the command ran and its result is not a success (a
//! fault, a failed check, a mismatch) or it failed at run time, 2 bad input (arguments,
//! configuration: nothing was started), 130 stopped by SIGINT/SIGTERM.

use std::fmt::Display;

/// How a command that ran to its end came out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// It did what was asked and found nothing wrong.
    Success,
    /// It ran, and what it found is not a success (a fault, a failed check, a mismatch).
    Failure,
    /// It was stopped by SIGINT/SIGTERM.
    Stopped,
}

impl Outcome {
    /// [`Outcome::Success`] if `ok`, else [`Outcome::Failure`].
    pub fn success_if(ok: bool) -> Self {
        if ok { Self::Success } else { Self::Failure }
    }
}

/// Why a command could not do its work; the message is printed once, by `main`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CommandError {
    /// Bad arguments or configuration; nothing was started.
    BadInput(String),
    /// It failed while running.
    Failed(String),
}

impl CommandError {
    /// Bad input, with its message.
    pub fn bad_input(e: impl Display) -> Self {
        Self::BadInput(e.to_string())
    }

    /// A run-time failure, with its message.
    pub fn failed(e: impl Display) -> Self {
        Self::Failed(e.to_string())
    }
}

impl Display for CommandError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::BadInput(m) | Self::Failed(m) => f.write_str(m),
        }
    }
}

/// The result of every command.
pub type CommandResult = Result<Outcome, CommandError>;

/// The exit code of a command's result: the only place that decides it.
pub fn exit_code(result: &CommandResult) -> u8 {
    match result {
        Ok(Outcome::Success) => 0,
        Ok(Outcome::Failure) | Err(CommandError::Failed(_)) => 1,
        Err(CommandError::BadInput(_)) => 2,
        Ok(Outcome::Stopped) => 130,
    }
}

/// Prints `value` as one line of JSON on stdout.
pub fn print_json<T: serde::Serialize>(value: &T) -> Result<(), CommandError> {
    let j = serde_json::to_string(value).map_err(CommandError::failed)?;
    println!("{j}");
    Ok(())
}

/// Prints a command's report: one line of JSON with `json`, else its text.
pub fn print_report<T: serde::Serialize>(
    json: bool,
    report: &T,
    text: impl FnOnce(&T) -> String,
) -> Result<(), CommandError> {
    if json {
        print_json(report)
    } else {
        print!("{}", text(report));
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_results_are_mapped_expect_the_documented_exit_codes() {
        assert_eq!(exit_code(&Ok(Outcome::Success)), 0);
        assert_eq!(exit_code(&Ok(Outcome::Failure)), 1);
        assert_eq!(exit_code(&Err(CommandError::failed("x"))), 1);
        assert_eq!(exit_code(&Err(CommandError::bad_input("x"))), 2);
        assert_eq!(exit_code(&Ok(Outcome::Stopped)), 130);
    }
}
