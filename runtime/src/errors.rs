//! One way to show an error with its causes on one line: each message names
//! only its own problem and keeps the error below it as its source, so the
//! chain says each part once (`{:#}` of an `anyhow::Error` prints the same).

use std::error::Error;
use std::fmt;

/// `e` and every source below it, joined by `: `.
pub struct Chain<'a>(pub &'a (dyn Error + 'static));

impl fmt::Display for Chain<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)?;
        let mut s = self.0.source();
        while let Some(e) = s {
            write!(f, ": {e}")?;
            s = e.source();
        }
        Ok(())
    }
}

/// [`Chain`] as a string.
pub fn chain(e: &(dyn Error + 'static)) -> String {
    Chain(e).to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    #[error("cannot read {path}")]
    struct Read {
        path: String,
        source: std::io::Error,
    }

    #[test]
    fn a_chain_names_each_cause_once() {
        let e = Read {
            path: "a.toml".into(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
        };
        assert_eq!(e.to_string(), "cannot read a.toml");
        assert_eq!(chain(&e), "cannot read a.toml: no such file");
    }
}
