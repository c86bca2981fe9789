//! `[law]`: which tracking law a fleet flies, and the laws a build knows.
//!
//! Two laws are built in: the paper's (`kind = "consensus"`, the default, its gains from
//! `[gains]`) and the benchmark of Li et al. 2013 (`kind = "li2013"`). A program that links
//! this crate adds its own with [`register`] before it loads a scenario; the `coordinator` and
//! `agent` binaries built with it then fly that law in every mode (`docs/laws.md`).

use std::ops::Range;
use std::sync::{Arc, PoisonError, RwLock};

use control::channel::{ConsensusGains, Li2013Gains};
use control::design::{self, ChannelModel};
use control::law::{TrackingLaw, LI2013_LAW, PAPER_LAW};
use control::topology::Topology;
use nalgebra::RowVector2;
use serde::de::DeserializeOwned;
use serde::Deserialize;

use crate::check::{Checker, ScenarioError, Seg};

/// Reads a registered law's `[law]` table into the law every agent of the fleet flies (the
/// leader's reference reaches it through [`control::law::ChannelView::leader_reference`]).
pub type LawParser = fn(&LawParams) -> Result<Arc<dyn TrackingLaw>, ScenarioError>;

/// A law a build adds: its `kind` and the function that reads its keys.
#[derive(Debug, Clone, Copy)]
pub struct LawEntry {
    /// What `[law] kind` names it by.
    pub kind: &'static str,
    pub parse: LawParser,
}

/// Why [`register`] refused a law.
#[derive(Debug, thiserror::Error)]
pub enum RegisterError {
    #[error("the law kind `{0}` is taken (built in, or registered already)")]
    Taken(&'static str),
    #[error("the law kind `{0}` is not a name: use letters, digits, `-` and `_`")]
    BadName(&'static str),
}

static REGISTERED: RwLock<Vec<LawEntry>> = RwLock::new(Vec::new());

/// Add a law this program flies; call it before any scenario is loaded (first thing in `main`).
pub fn register(entry: LawEntry) -> Result<(), RegisterError> {
    let good_name = !entry.kind.is_empty()
        && entry
            .kind
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    if !good_name {
        return Err(RegisterError::BadName(entry.kind));
    }
    let mut registered = REGISTERED.write().unwrap_or_else(PoisonError::into_inner);
    if [PAPER_LAW, LI2013_LAW].contains(&entry.kind)
        || registered.iter().any(|known| known.kind == entry.kind)
    {
        return Err(RegisterError::Taken(entry.kind));
    }
    registered.push(entry);
    Ok(())
}

/// [`register`] each of `laws`, up to the first refused.
pub fn register_all(laws: &[LawEntry]) -> Result<(), RegisterError> {
    laws.iter().try_for_each(|&law| register(law))
}

/// Every law kind this program flies, built-in first.
pub fn known_kinds() -> Vec<&'static str> {
    let registered = REGISTERED.read().unwrap_or_else(PoisonError::into_inner);
    [PAPER_LAW, LI2013_LAW]
        .into_iter()
        .chain(registered.iter().map(|entry| entry.kind))
        .collect()
}

fn registered_parser(kind: &str) -> Option<LawParser> {
    let registered = REGISTERED.read().unwrap_or_else(PoisonError::into_inner);
    registered
        .iter()
        .find(|entry| entry.kind == kind)
        .map(|entry| entry.parse)
}

/// Gains of the Li et al. 2013 benchmark, with where they came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Li2013Design {
    pub gains: Li2013Gains<2>,
    /// 1 / min Re(lambda) of the followers' block of H: the least coupling Li et al. allow.
    pub min_coupling: f64,
}

/// The law a scenario flies.
#[derive(Debug, Clone)]
pub enum LawChoice {
    /// The paper's law with the scenario's `[gains]` (formation flight: its own gains on x, y).
    Paper,
    /// Li et al. 2013 for the followers; the leader keeps the paper's law to track r.
    Li2013(Li2013Design),
    /// A law registered by this program ([`register`]), flown by every agent.
    Registered(Arc<dyn TrackingLaw>),
}

impl LawChoice {
    /// Its `[law] kind`.
    pub fn kind(&self) -> &str {
        match self {
            LawChoice::Paper => PAPER_LAW,
            LawChoice::Li2013(_) => LI2013_LAW,
            LawChoice::Registered(law) => law.kind(),
        }
    }
}

/// `[law]` as read: its kind; the rest are the law's own keys.
#[derive(Debug, Deserialize)]
pub(crate) struct RawLaw {
    pub(crate) kind: String,
    #[serde(flatten)]
    _keys: toml::Table,
}

/// What a law's parser is given: its `[law]` keys, and what the scenario settled before them.
pub struct LawParams<'a> {
    pub(crate) checker: &'a Checker<'a>,
    /// The paper's gains from `[gains]` (designed from poles or given), for a law that starts
    /// from them.
    pub paper_gains: ConsensusGains<2>,
    /// The graph the run starts with.
    pub topology: &'a Topology,
    /// The control tick.
    pub dt_s: f64,
}

impl LawParams<'_> {
    /// The `[law]` table's keys other than `kind`, read into `T` (use
    /// `#[serde(deny_unknown_fields)]` so that a misspelt key is refused); an error names the
    /// file, the line and the key.
    pub fn parse<T: DeserializeOwned>(&self) -> Result<T, ScenarioError> {
        let text = self.checker.text;
        let document =
            toml::de::DeTable::parse(text).map_err(|error| self.error_at(None, error.message()))?;
        let law = document
            .into_inner()
            .remove("law")
            .ok_or_else(|| self.error("kind", "there is no `[law]` table"))?;
        let span = law.span();
        let toml::de::DeValue::Table(mut keys) = law.into_inner() else {
            return Err(self.error_at(Some(span.start), "`law` must be a table"));
        };
        keys.remove("kind");
        let key_spans: Vec<(String, Range<usize>)> = keys
            .iter()
            .map(|(key, value)| {
                let whole = key.span().start..value.span().end.max(key.span().end);
                (key.get_ref().to_string(), whole)
            })
            .collect();
        let table = toml::Spanned::new(span, keys);
        T::deserialize(toml::de::Deserializer::from(table)).map_err(|error| {
            let at = error.span().map(|s| s.start);
            let key = at.and_then(|at| {
                key_spans
                    .iter()
                    .find(|(_, whole)| whole.contains(&at))
                    .map(|(key, _)| key.clone())
            });
            match key {
                Some(key) => self.error(&key, error.message()),
                None => self.error_at(at, error.message()),
            }
        })
    }

    /// An error at `[law]`'s key `key` (its line when the file has it).
    pub fn error(&self, key: &str, message: impl Into<String>) -> ScenarioError {
        self.checker
            .error(&[Seg::Key("law"), Seg::Key(key)], message)
    }

    fn error_at(&self, offset: Option<usize>, message: &str) -> ScenarioError {
        let line = offset.map(|o| {
            self.checker.text[..o.min(self.checker.text.len())]
                .matches('\n')
                .count()
                + 1
        });
        ScenarioError::Invalid {
            path: self.checker.path.to_path_buf(),
            line: line.or_else(|| self.checker.line_of(&[Seg::Key("law")])),
            key: "law".to_string(),
            message: message.to_string(),
        }
    }
}

impl Checker<'_> {
    /// The law `[law]` names, read by its own parser. The built-in Li et al. 2013 is read here
    /// (it needs the graph's followers' block); a registered law by the function it was
    /// registered with.
    pub(crate) fn law(
        &self,
        raw: Option<&RawLaw>,
        params: &LawParams,
    ) -> Result<LawChoice, ScenarioError> {
        let Some(raw) = raw else {
            return Ok(LawChoice::Paper);
        };
        match raw.kind.as_str() {
            PAPER_LAW => {
                params.parse::<NoKeys>()?;
                Ok(LawChoice::Paper)
            }
            LI2013_LAW => Ok(LawChoice::Li2013(
                self.li2013(&params.parse()?, params.topology)?,
            )),
            kind => match registered_parser(kind) {
                Some(parse) => Ok(LawChoice::Registered(parse(params)?)),
                None => Err(params.error(
                    "kind",
                    format!(
                        "`{kind}` is not a law this program knows; it knows {}",
                        known_kinds()
                            .iter()
                            .map(|k| format!("`{k}`"))
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                )),
            },
        }
    }

    /// `[law] kind = "li2013"`: the followers' gains, c from the graph when not given.
    fn li2013(&self, raw: &RawLi2013, topology: &Topology) -> Result<Li2013Design, ScenarioError> {
        use Seg::Key;
        let model = ChannelModel::double_integrator();
        let followers_min_re = design::follower_block_min_re(topology).unwrap_or(1.0);
        if followers_min_re <= 0.0 {
            return Err(self.error(
                &[Key("topology")],
                "the followers' block of H is singular: Li et al. 2013 needs every follower \
                 reached from the leader",
            ));
        }
        let min_coupling = 1.0 / followers_min_re;
        let k = match raw.k {
            Some(k) => self.finite(&[Key("law"), Key("k")], k)?,
            None => {
                let k = design::li2013_feedback(&model);
                [k[0], k[1]]
            }
        };
        let coupling = match raw.coupling {
            Some(c) => self.positive(&[Key("law"), Key("coupling")], c)?,
            None => min_coupling,
        };
        let rho = self.positive(&[Key("law"), Key("rho")], raw.rho.unwrap_or(1.0))?;
        let kappa = self.positive(&[Key("law"), Key("kappa")], raw.kappa.unwrap_or(0.1))?;
        Ok(Li2013Design {
            gains: Li2013Gains {
                k: RowVector2::new(k[0], k[1]),
                coupling,
                rho,
                kappa,
            },
            min_coupling,
        })
    }
}

/// `[law] kind = "li2013"`'s keys.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawLi2013 {
    k: Option<[f64; 2]>,
    coupling: Option<f64>,
    rho: Option<f64>,
    kappa: Option<f64>,
}

/// The paper's law takes its keys from `[gains]`; `[law]` holds only its kind.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct NoKeys {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_law_must_have_a_name_of_its_own() {
        fn parse(_: &LawParams) -> Result<Arc<dyn TrackingLaw>, ScenarioError> {
            unreachable!("not called")
        }
        let taken = register(LawEntry {
            kind: PAPER_LAW,
            parse,
        });
        assert!(
            matches!(taken, Err(RegisterError::Taken(PAPER_LAW))),
            "{taken:?}"
        );
        let bad = register(LawEntry {
            kind: "two words",
            parse,
        });
        assert!(matches!(bad, Err(RegisterError::BadName(_))), "{bad:?}");
        assert!(register(LawEntry {
            kind: "test-law-a",
            parse
        })
        .is_ok());
        assert!(matches!(
            register(LawEntry {
                kind: "test-law-a",
                parse
            }),
            Err(RegisterError::Taken(_))
        ));
        assert!(known_kinds().contains(&"test-law-a"));
    }
}
