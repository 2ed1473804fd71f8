//! The one error type of the core: every public function validates its input and says precisely
//! what is wrong, so that bindings can turn it into a Python `ValueError` instead of a panic.

use std::fmt;

/// Invalid input to a core function; the message names the argument and the problem.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InvalidInput(pub String);

impl fmt::Display for InvalidInput {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for InvalidInput {}

/// Result of a validated core operation.
pub type Result<T> = std::result::Result<T, InvalidInput>;

/// Build an [`InvalidInput`] error from a format string: `invalid!("weights[{i}] is negative")`.
#[macro_export]
macro_rules! invalid {
    ($($arg:tt)*) => { $crate::error::InvalidInput(format!($($arg)*)) };
}
