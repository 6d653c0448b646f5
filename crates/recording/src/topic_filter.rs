//! Topic selection for reads: everything, glob patterns (`sensor/*`, `gt/**`), or a predicate.

use std::fmt;
use std::sync::Arc;

use crate::error::RecordingError;

#[derive(Debug, Clone, PartialEq, Eq)]
enum Segment {
    /// `**`: any number of segments, zero included.
    AnyDepth,
    /// One segment; `*` inside it matches any run of characters (never `/`).
    One(String),
}

/// A topic glob: `/`-separated segments where `*` matches one segment (or, inside a segment, any
/// characters of it, as in `slam-*`) and `**` matches any number of segments, zero included, so
/// `gt/**` matches `gt`, `gt/obbs` and `gt/depth/rgb`. Leading and trailing `/` are ignored.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicGlob {
    pattern: String,
    segments: Vec<Segment>,
}

impl TopicGlob {
    /// Parses a pattern; empty patterns, empty segments and `**` inside a segment are errors.
    pub fn new(pattern: &str) -> Result<Self, RecordingError> {
        let invalid = |reason| RecordingError::InvalidPattern {
            pattern: pattern.to_string(),
            reason,
        };
        let trimmed = pattern.trim_matches('/');
        if trimmed.is_empty() {
            return Err(invalid("the pattern is empty"));
        }
        let mut segments = Vec::new();
        for seg in trimmed.split('/') {
            if seg.is_empty() {
                return Err(invalid("empty segment (`//`)"));
            }
            if seg == "**" {
                // Consecutive `**` mean the same as one.
                if segments.last() != Some(&Segment::AnyDepth) {
                    segments.push(Segment::AnyDepth);
                }
            } else if seg.contains("**") {
                return Err(invalid("`**` must be a whole segment"));
            } else {
                segments.push(Segment::One(seg.to_string()));
            }
        }
        Ok(Self {
            pattern: pattern.to_string(),
            segments,
        })
    }

    /// The pattern as given.
    pub fn as_str(&self) -> &str {
        &self.pattern
    }

    /// Whether `topic` matches.
    pub fn matches(&self, topic: &str) -> bool {
        let parts: Vec<&str> = topic.trim_matches('/').split('/').collect();
        match_segments(&self.segments, &parts)
    }
}

fn match_segments(pats: &[Segment], parts: &[&str]) -> bool {
    match pats.split_first() {
        None => parts.is_empty(),
        Some((Segment::AnyDepth, rest)) => {
            (0..=parts.len()).any(|skip| match_segments(rest, &parts[skip..]))
        }
        Some((Segment::One(p), rest)) => match parts.split_first() {
            Some((first, tail)) => {
                match_within(p.as_bytes(), first.as_bytes()) && match_segments(rest, tail)
            }
            None => false,
        },
    }
}

/// Wildcard match of one segment: `*` matches any (possibly empty) run of bytes.
fn match_within(pat: &[u8], text: &[u8]) -> bool {
    let (mut p, mut t) = (0usize, 0usize);
    let mut star: Option<(usize, usize)> = None;
    while t < text.len() {
        if p < pat.len() && pat[p] == b'*' {
            star = Some((p, t));
            p += 1;
        } else if p < pat.len() && pat[p] == text[t] {
            p += 1;
            t += 1;
        } else if let Some((sp, st)) = star {
            p = sp + 1;
            t = st + 1;
            star = Some((sp, st + 1));
        } else {
            return false;
        }
    }
    while p < pat.len() && pat[p] == b'*' {
        p += 1;
    }
    p == pat.len() && !text.is_empty()
}

/// Which topics a read yields.
#[derive(Clone, Default)]
pub enum TopicFilter {
    /// Every topic.
    #[default]
    All,
    /// Topics matching any of the globs.
    Globs(Vec<TopicGlob>),
    /// Topics for which the function returns true.
    Predicate(Arc<dyn Fn(&str) -> bool + Send + Sync>),
}

impl TopicFilter {
    /// Topics matching any of `patterns` (see [`TopicGlob`]).
    pub fn globs<I, S>(patterns: I) -> Result<Self, RecordingError>
    where
        I: IntoIterator<Item = S>,
        S: AsRef<str>,
    {
        let globs = patterns
            .into_iter()
            .map(|p| TopicGlob::new(p.as_ref()))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(TopicFilter::Globs(globs))
    }

    /// Topics accepted by `f`.
    pub fn predicate(f: impl Fn(&str) -> bool + Send + Sync + 'static) -> Self {
        TopicFilter::Predicate(Arc::new(f))
    }

    /// Whether `topic` passes.
    pub fn matches(&self, topic: &str) -> bool {
        match self {
            TopicFilter::All => true,
            TopicFilter::Globs(globs) => globs.iter().any(|g| g.matches(topic)),
            TopicFilter::Predicate(f) => f(topic),
        }
    }
}

impl fmt::Debug for TopicFilter {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TopicFilter::All => f.write_str("All"),
            TopicFilter::Globs(g) => f
                .debug_list()
                .entries(g.iter().map(TopicGlob::as_str))
                .finish(),
            TopicFilter::Predicate(_) => f.write_str("Predicate(..)"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(p: &str, t: &str) -> bool {
        TopicGlob::new(p).unwrap().matches(t)
    }

    #[test]
    fn star_matches_exactly_one_segment() {
        assert!(m("sensor/*", "sensor/points"));
        assert!(!m("sensor/*", "sensor/rgb/frame"));
        assert!(!m("sensor/*", "sensor"));
        assert!(m("sensor/*/frame", "sensor/slam-left/frame"));
        assert!(!m("sensor/*/frame", "sensor/points"));
        assert!(m("/sensor/points/", "sensor/points"));
    }

    #[test]
    fn double_star_matches_any_depth() {
        assert!(m("gt/**", "gt"));
        assert!(m("gt/**", "gt/obbs"));
        assert!(m("gt/**", "gt/depth/rgb"));
        assert!(!m("gt/**", "pred/obbs"));
        assert!(m("**/frame", "sensor/rgb/frame"));
        assert!(m("**", "anything/at/all"));
        assert!(m("**/obbs", "obbs"));
        assert!(m("sensor/**/frame", "sensor/frame"));
        assert!(!m("sensor/**/frame", "sensor/rgb/frame/x"));
    }

    #[test]
    fn star_inside_a_segment() {
        assert!(m("sensor/slam-*/frame", "sensor/slam-left/frame"));
        assert!(!m("sensor/slam-*/frame", "sensor/rgb/frame"));
        assert!(m("sensor/*-right/*", "sensor/slam-right/frame"));
        assert!(m("a*b*c", "abc"));
        assert!(m("a*b*c", "axxbyyc"));
        assert!(!m("a*b*c", "axxbyy"));
    }

    #[test]
    fn malformed_patterns_are_errors() {
        for p in ["", "/", "a//b", "a/x**/b"] {
            let e = TopicGlob::new(p).unwrap_err();
            assert!(
                matches!(e, RecordingError::InvalidPattern { .. }),
                "{p}: {e}"
            );
        }
    }

    #[test]
    fn filters_combine_globs_and_predicates() {
        let f = TopicFilter::globs(["gt/**", "sensor/points"]).unwrap();
        assert!(f.matches("gt/obbs") && f.matches("sensor/points"));
        assert!(!f.matches("sensor/rgb/frame"));
        let p = TopicFilter::predicate(|t| t.ends_with("/frame"));
        assert!(p.matches("sensor/rgb/frame") && !p.matches("gt/obbs"));
        assert!(TopicFilter::All.matches("x"));
    }
}
