//! Where in a TOML file a problem is, and the one way to say it:
//! `file:line:column: key: message`, the line and column 1-based (the column
//! in bytes), the key a dotted path such as `sensor[3].rotation_deg` (array
//! indices from 0). Every TOML file of the rig (rig.toml, the scenario, the
//! calibration file) reports its errors through [`TomlError`].
//!
//! serde's errors carry a byte span but not the key, and the checks that run
//! after parsing know the key but not the span; [`TomlDocument`] (feature
//! `toml`) indexes every key and array element with its span to join the two.

use std::fmt;
use std::path::{Path, PathBuf};

/// A place in a TOML file: the file, the 1-based line and column, and the
/// dotted key there (empty for the document itself or a syntax error).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TomlLocation {
    pub file: PathBuf,
    pub line: usize,
    pub column: usize,
    pub key: String,
}

impl TomlLocation {
    /// The place of byte `offset` of `text`, about `key`.
    pub fn at_offset(file: &Path, text: &str, offset: usize, key: impl Into<String>) -> Self {
        let (line, column) = line_col(text, offset);
        Self {
            file: file.to_owned(),
            line,
            column,
            key: key.into(),
        }
    }
}

impl fmt::Display for TomlLocation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}:{}", self.file.display(), self.line, self.column)?;
        if !self.key.is_empty() {
            write!(f, ": {}", self.key)?;
        }
        Ok(())
    }
}

/// A problem at a place of a TOML file: `file:line:column: key: message`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TomlError {
    pub location: TomlLocation,
    pub message: String,
}

impl TomlError {
    /// The dotted key the problem is about, if it names one.
    pub fn key(&self) -> Option<&str> {
        Some(self.location.key.as_str()).filter(|k| !k.is_empty())
    }
}

impl fmt::Display for TomlError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.location, self.message)
    }
}

impl std::error::Error for TomlError {}

/// 1-based line and column (in bytes) of a byte offset; an offset past the
/// end is the end.
pub fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text.as_bytes()[..offset.min(text.len())];
    let line = before.iter().filter(|&&b| b == b'\n').count() + 1;
    let start = before
        .iter()
        .rposition(|&b| b == b'\n')
        .map_or(0, |p| p + 1);
    (line, before.len() - start + 1)
}

#[cfg(feature = "toml")]
pub use document::TomlDocument;

#[cfg(feature = "toml")]
mod document {
    use super::{TomlError, TomlLocation};
    use std::ops::Range;
    use std::path::Path;
    use toml::de::{DeTable, DeValue};

    /// One addressable node of the document.
    #[derive(Debug, Clone)]
    struct Entry {
        path: String,
        /// The span of the key, for table entries (array elements have none).
        key: Option<Range<usize>>,
        /// The span of the value.
        value: Range<usize>,
    }

    /// A TOML text with the dotted path and span of every key and array
    /// element, to put a place to every error about it.
    #[derive(Debug, Clone)]
    pub struct TomlDocument<'a> {
        file: &'a Path,
        text: &'a str,
        /// Made on first need where the document was opened [`Self::lazily`].
        entries: std::sync::OnceLock<Vec<Entry>>,
    }

    impl<'a> TomlDocument<'a> {
        /// Index `text`, read from `file`; a syntax error is located where
        /// the parser stopped.
        pub fn parse(text: &'a str, file: &'a Path) -> Result<Self, TomlError> {
            let entries = index(text, file)?;
            Ok(Self {
                file,
                text,
                entries: entries.into(),
            })
        }

        /// `text`, read from `file`, indexed only where an error needs a
        /// place: a syntax error is then [`Self::deserialize`]'s, in the
        /// words [`Self::parse`] gives it. For large files read often (a
        /// calibration's covariance is ten thousand numbers, and indexing
        /// them cost as much as deserializing them).
        pub fn lazily(text: &'a str, file: &'a Path) -> Self {
            Self {
                file,
                text,
                entries: std::sync::OnceLock::new(),
            }
        }

        fn entries(&self) -> &[Entry] {
            // A document whose syntax fails has no entries: its error came
            // from `deserialize` first.
            self.entries
                .get_or_init(|| index(self.text, self.file).unwrap_or_default())
        }

        /// The document deserialized, serde's errors located at their key.
        pub fn deserialize<T: serde::de::DeserializeOwned>(&self) -> Result<T, TomlError> {
            toml::from_str(self.text).map_err(|e| {
                if self.entries.get().is_none() {
                    if let Err(syntax) = index(self.text, self.file) {
                        return syntax;
                    }
                }
                self.serde_error(&e)
            })
        }

        /// `message` about `key`, at the key where the document writes it,
        /// else at the nearest enclosing key it writes (a missing key is
        /// reported at its table).
        pub fn error_at(&self, key: &str, message: impl Into<String>) -> TomlError {
            TomlError {
                location: self.location_of(key),
                message: message.into(),
            }
        }

        /// Where `key` is written (see [`Self::error_at`]).
        pub fn location_of(&self, key: &str) -> TomlLocation {
            TomlLocation::at_offset(self.file, self.text, self.offset_of_nearest(key), key)
        }

        /// A serde error of this document, at the key its span falls in, in
        /// the words every TOML file of the rig uses: `unknown key; expected
        /// one of …`, `missing key`, `expected …, found …`, or serde's own.
        pub fn serde_error(&self, e: &toml::de::Error) -> TomlError {
            let message = e.message().trim();
            let span: Range<usize> = e.span().unwrap_or(0..0);
            // toml gives the whole document (or nothing) for the top level.
            let whole =
                span.start == 0 && (span.end == 0 || span.end >= self.text.trim_end().len());
            let at = if whole {
                ""
            } else {
                self.path_enclosing(&span).unwrap_or("")
            };
            let with_field = |name: &str| {
                if at.is_empty() {
                    name.to_owned()
                } else if at.rsplit(['.', ']']).next() == Some(name) {
                    at.to_owned()
                } else {
                    format!("{at}.{name}")
                }
            };
            let (key, message) = if let Some(rest) = message.strip_prefix("unknown field") {
                let expected = rest
                    .find("expected")
                    .map(|i| format!("; {}", &rest[i..]))
                    .unwrap_or_default();
                (
                    with_field(quoted_name(rest).unwrap_or("?")),
                    format!("unknown key{expected}"),
                )
            } else if let Some(rest) = message.strip_prefix("missing field") {
                (
                    with_field(quoted_name(rest).unwrap_or("?")),
                    "missing key".to_owned(),
                )
            } else if let Some(rest) = message.strip_prefix("invalid value: ") {
                // serde's "invalid value: <found>, expected <what>".
                let m = match rest.rsplit_once(", expected ") {
                    Some((found, what)) => format!("expected {what}, found {found}"),
                    None => rest.to_owned(),
                };
                (at.to_owned(), m)
            } else {
                (at.to_owned(), message.to_owned())
            };
            TomlError {
                location: TomlLocation::at_offset(self.file, self.text, span.start, key),
                message,
            }
        }

        /// The innermost path whose key or value span encloses all of `span`
        /// (serde's span of a missing key is its whole table; of a wrong
        /// value, the value). `None` for the document itself.
        fn path_enclosing(&self, span: &Range<usize>) -> Option<&str> {
            let encloses = |r: &Range<usize>| r.start <= span.start && span.end <= r.end;
            self.entries()
                .iter()
                .filter_map(|e| {
                    let in_key = e.key.as_ref().filter(|k| encloses(k));
                    let in_value = encloses(&e.value).then_some(&e.value);
                    in_key.or(in_value).map(|r| (r.end - r.start, e))
                })
                .min_by_key(|(len, _)| *len)
                .map(|(_, e)| e.path.as_str())
        }

        /// Where `path` is written: its key for a table entry, its value for
        /// an array element; `None` if the document does not contain it.
        fn offset_of(&self, path: &str) -> Option<usize> {
            self.entries()
                .iter()
                .find(|e| e.path == path)
                .map(|e| e.key.as_ref().unwrap_or(&e.value).start)
        }

        /// [`Self::offset_of`] for `path`, else for the nearest enclosing
        /// path the document contains; the start of the document for none.
        fn offset_of_nearest(&self, path: &str) -> usize {
            let mut p = path;
            loop {
                if let Some(o) = self.offset_of(p) {
                    return o;
                }
                match p.rfind(['.', '[']) {
                    Some(i) => p = &p[..i],
                    None => return 0,
                }
            }
        }
    }

    /// Every key and array element of `text` with its path and spans; a
    /// syntax error located where the parser stopped.
    fn index(text: &str, file: &Path) -> Result<Vec<Entry>, TomlError> {
        let doc = DeTable::parse(text).map_err(|e| TomlError {
            location: TomlLocation::at_offset(file, text, e.span().map_or(0, |s| s.start), ""),
            message: format!("not valid TOML: {}", e.message().trim()),
        })?;
        let mut entries = Vec::new();
        walk_table(doc.get_ref(), "", &mut entries);
        Ok(entries)
    }

    /// The backquoted name at the start of a serde message (`` `x`, …``).
    fn quoted_name(message: &str) -> Option<&str> {
        let start = message.find('`')? + 1;
        let len = message[start..].find('`')?;
        Some(&message[start..start + len])
    }

    fn join(prefix: &str, key: &str) -> String {
        if prefix.is_empty() {
            key.to_owned()
        } else {
            format!("{prefix}.{key}")
        }
    }

    fn walk_table(table: &DeTable<'_>, prefix: &str, out: &mut Vec<Entry>) {
        for (key, value) in table.iter() {
            let path = join(prefix, key.get_ref());
            out.push(Entry {
                path: path.clone(),
                key: Some(key.span()),
                value: value.span(),
            });
            walk_value(value.get_ref(), &path, out);
        }
    }

    fn walk_value(value: &DeValue<'_>, path: &str, out: &mut Vec<Entry>) {
        match value {
            DeValue::Table(t) => walk_table(t, path, out),
            DeValue::Array(items) => {
                for (i, item) in items.iter().enumerate() {
                    let p = format!("{path}[{i}]");
                    out.push(Entry {
                        path: p.clone(),
                        key: None,
                        value: item.span(),
                    });
                    walk_value(item.get_ref(), &p, out);
                }
            }
            _ => {}
        }
    }

    #[cfg(test)]
    mod tests {
        use super::*;
        use serde::Deserialize;

        const DOC: &str = "a = 1\n[t]\nb = [1, 2]\n[[s]]\nc = \"x\"\n[[s]]\nc = \"y\"\nd = 3\n";

        fn doc() -> TomlDocument<'static> {
            TomlDocument::parse(DOC, Path::new("d.toml")).unwrap()
        }

        #[test]
        fn paths_and_places() {
            let d = doc();
            assert_eq!(d.location_of("s[1].d").to_string(), "d.toml:8:1: s[1].d");
            assert_eq!(d.location_of("t.b[1]").to_string(), "d.toml:3:9: t.b[1]");
            let o = d.offset_of("t.b[1]").unwrap();
            assert_eq!(d.path_enclosing(&(o..o + 1)), Some("t.b[1]"));
            let c = DOC.find("\"y\"").unwrap();
            assert_eq!(d.path_enclosing(&(c..c + 3)), Some("s[1].c"));
            // A key the document lacks is reported at its table.
            assert_eq!(d.location_of("s[1].zz").line, 6);
            assert_eq!(
                d.error_at("s[1].zz", "expected more").to_string(),
                "d.toml:6:1: s[1].zz: expected more"
            );
        }

        #[derive(Debug, Deserialize)]
        #[serde(deny_unknown_fields)]
        #[allow(dead_code)] // read by serde only
        struct Doc {
            a: u32,
            q: u32,
        }

        #[test]
        fn serde_errors_name_their_key() {
            let text = "a = 1\n";
            let d = TomlDocument::parse(text, Path::new("x.toml")).unwrap();
            let e = d.deserialize::<Doc>().unwrap_err();
            assert_eq!(e.to_string(), "x.toml:1:1: q: missing key");
            let text = "a = 1\nq = 2\nr = 3\n";
            let d = TomlDocument::parse(text, Path::new("x.toml")).unwrap();
            let e = d.deserialize::<Doc>().unwrap_err();
            assert_eq!(
                e.to_string(),
                "x.toml:3:1: r: unknown key; expected `a` or `q`"
            );
            let text = "a = -1\nq = 2\n";
            let d = TomlDocument::parse(text, Path::new("x.toml")).unwrap();
            let e = d.deserialize::<Doc>().unwrap_err();
            assert_eq!(
                e.to_string(),
                "x.toml:1:5: a: expected u32, found integer `-1`"
            );
            let e = TomlDocument::parse("a = = 1", Path::new("x.toml")).unwrap_err();
            assert!(
                e.to_string().starts_with("x.toml:1:5: not valid TOML: "),
                "{e}"
            );
            assert_eq!(e.key(), None);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_and_columns_are_one_based() {
        let text = "ab\ncd\n";
        assert_eq!(line_col(text, 0), (1, 1));
        assert_eq!(line_col(text, 1), (1, 2));
        assert_eq!(line_col(text, 3), (2, 1));
        assert_eq!(line_col(text, 100), (3, 1));
    }
}
