//! Where a scenario's errors point: the key path into the TOML document ([`Seg`]), the line it
//! is on, and the error that names both ([`ScenarioError`]). Every table's checks build their
//! errors with a [`Checker`].

use std::path::{Path, PathBuf};

use control::design;

/// Why a scenario could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("{}: cannot read the scenario: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {message}", path.display())]
    Syntax { path: PathBuf, message: String },
    #[error("{}{}: `{key}`: {message}", path.display(), line.map(|l| format!(":{l}")).unwrap_or_default())]
    Invalid {
        path: PathBuf,
        line: Option<usize>,
        key: String,
        message: String,
    },
    /// The gains fail a check of the design; the refusal keeps H, its eigenvalues and the
    /// poles so that `coordinator design` can show them.
    #[error("{}{}: `{key}`: {message}", path.display(), line.map(|l| format!(":{l}")).unwrap_or_default())]
    Design {
        path: PathBuf,
        line: Option<usize>,
        key: String,
        message: String,
        refused: Box<design::RefusedDesign>,
    },
}

/// One step of a key path into the TOML document.
#[derive(Clone, Copy)]
pub(crate) enum Seg<'a> {
    Key(&'a str),
    Index(usize),
}

pub(crate) struct Checker<'a> {
    pub(crate) path: &'a Path,
    pub(crate) text: &'a str,
    /// Leave the consensus gains' certificate to whoever asks for it
    /// ([`crate::Scenario::load_trusting_design`]).
    pub(crate) trust_design: bool,
}

impl Checker<'_> {
    pub(crate) fn error(&self, key: &[Seg], message: impl Into<String>) -> ScenarioError {
        ScenarioError::Invalid {
            path: self.path.to_path_buf(),
            line: self.line_of(key),
            key: key_text(key),
            message: message.into(),
        }
    }

    /// A design refused at `key`, its message after `prefix`.
    pub(crate) fn refused(
        &self,
        key: &[Seg],
        prefix: String,
        refused: Box<design::RefusedDesign>,
    ) -> ScenarioError {
        ScenarioError::Design {
            path: self.path.to_path_buf(),
            line: self.line_of(key),
            key: key_text(key),
            message: format!("{prefix}{refused}"),
            refused,
        }
    }

    /// Line of the deepest part of `key` present in the file (1-based).
    pub(crate) fn line_of(&self, key: &[Seg]) -> Option<usize> {
        let document = toml::de::DeTable::parse(self.text).ok()?;
        let mut offset = None;
        let mut table = Some(document.get_ref());
        let mut array: Option<&toml::de::DeArray> = None;
        for seg in key {
            let value = match seg {
                Seg::Key(name) => table?
                    .iter()
                    .find(|(k, _)| k.get_ref().as_ref() == *name)
                    .map(|(k, v)| {
                        offset = Some(k.span().start);
                        v
                    }),
                Seg::Index(i) => array?.get(*i).inspect(|v| offset = Some(v.span().start)),
            };
            let Some(value) = value else { break };
            table = None;
            array = None;
            match value.get_ref() {
                toml::de::DeValue::Table(t) => table = Some(t),
                toml::de::DeValue::Array(a) => array = Some(a),
                _ => {}
            }
        }
        offset.map(|o| self.text[..o.min(self.text.len())].matches('\n').count() + 1)
    }

    pub(crate) fn positive(&self, key: &[Seg], value: f64) -> Result<f64, ScenarioError> {
        if value.is_finite() && value > 0.0 {
            Ok(value)
        } else {
            Err(self.error(key, format!("must be a positive number, got {value}")))
        }
    }

    pub(crate) fn finite<const N: usize>(
        &self,
        key: &[Seg],
        values: [f64; N],
    ) -> Result<[f64; N], ScenarioError> {
        match values.iter().find(|v| !v.is_finite()) {
            Some(bad) => Err(self.error(key, format!("must be finite, got {bad}"))),
            None => Ok(values),
        }
    }
}

/// A parse error as the user should see it. Inside an internally tagged table (`kind = ...`,
/// as `[[reference.z]]` is) the toml crate reports an unknown key at the table's header; the
/// key's own line, the first at or after that header that sets it, is named instead.
pub(crate) fn syntax_error(path: &Path, text: &str, error: &toml::de::Error) -> ScenarioError {
    let message = error.message();
    let unknown = message
        .strip_prefix("unknown field `")
        .and_then(|rest| rest.split_once('`'))
        .map(|(name, _)| name);
    if let (Some(name), Some(span)) = (unknown, error.span()) {
        let header_line = text[..span.start.min(text.len())].matches('\n').count();
        let own_line = text
            .lines()
            .enumerate()
            .skip(header_line)
            .find(|(_, line)| {
                line.trim_start()
                    .strip_prefix(name)
                    .is_some_and(|rest| rest.trim_start().starts_with('='))
            });
        // Elsewhere the crate's own message (with its excerpt) already points at the key.
        if let Some((index, _)) = own_line.filter(|(index, _)| *index != header_line) {
            return ScenarioError::Invalid {
                path: path.to_path_buf(),
                line: Some(index + 1),
                key: name.to_string(),
                message: message.to_string(),
            };
        }
    }
    ScenarioError::Syntax {
        path: path.to_path_buf(),
        message: error.to_string().trim_end().to_string(),
    }
}

pub(crate) fn key_text(key: &[Seg]) -> String {
    let mut text = String::new();
    for seg in key {
        match seg {
            Seg::Key(name) => {
                if !text.is_empty() {
                    text.push('.');
                }
                text.push_str(name);
            }
            Seg::Index(i) => text.push_str(&format!("[{i}]")),
        }
    }
    text
}
