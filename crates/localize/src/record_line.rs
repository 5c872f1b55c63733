//! A quick reader of the record lines this crate writes: a capture's body
//! is mostly numbers (each sensor's `V_RX` of eq. 1, the reference's
//! prisms), and a general JSON parser spends most of a batch localization's
//! reading time on them.
//!
//! It reads only the exact form [`crate::capture::write_capture`] gives a
//! record (keys in their order, no spaces, no keys of a newer writer) and
//! answers `None` for anything else, which then goes to the general parser;
//! so it never reads a line differently from it, only faster. Numbers are
//! checked against JSON's grammar and converted by the standard library's
//! correctly rounded conversion, which gives the same `f64` as the general
//! parser's exact conversion.

use crate::SensorAddress;
use crate::capture::{CaptureRecord, Reference, SensorReading, SignalPath};

/// The record of `line` (without its line end) if it is in the written
/// form, else `None`.
pub(crate) fn parse(line: &[u8]) -> Option<CaptureRecord> {
    parse_with(line, false).map(|(record, _)| record)
}

/// [`parse`] that leaves the reference's numbers as text (checked against
/// JSON's grammar and known finite all the same, so the line is read or
/// left to the general parser exactly as by [`parse`]): the record without
/// its reference, and where that is in `line`, for [`reference`]. A
/// recursive fit needs the reference of a few points only.
pub(crate) fn parse_deferred(
    line: &[u8],
) -> Option<(CaptureRecord, Option<std::ops::Range<usize>>)> {
    parse_with(line, true)
}

/// The reference at `text`, a range [`parse_deferred`] gave of its line.
pub(crate) fn reference(text: &[u8]) -> Option<Reference> {
    let mut c = Cursor {
        b: text,
        s: std::str::from_utf8(text).ok()?,
        i: 0,
    };
    let r = c.reference(Cursor::num)?;
    (c.i == text.len()).then_some(r)
}

fn parse_with(line: &[u8], defer: bool) -> Option<(CaptureRecord, Option<std::ops::Range<usize>>)> {
    // Once per line: a number that needs the standard conversion is then
    // a slice of text (checking each number's bytes on their own costs
    // more, in calls).
    let text = std::str::from_utf8(line).ok()?;
    let mut c = Cursor {
        b: line,
        s: text,
        i: 0,
    };
    c.lit(b"{\"k\":")?;
    let k = u32::try_from(c.uint()?).ok()?;
    c.lit(b",\"reference\":")?;
    let mut deferred = None;
    let reference = if c.lit(b"null").is_some() {
        None
    } else if defer {
        let from = c.i;
        c.reference(Cursor::finite)?;
        deferred = Some(from..c.i);
        None
    } else {
        Some(c.reference(Cursor::num)?)
    };
    c.lit(b",\"sensors\":[")?;
    let mut sensors = Vec::with_capacity(8);
    if c.lit(b"]").is_none() {
        loop {
            sensors.push(c.sensor()?);
            if c.lit(b",").is_none() {
                c.lit(b"]")?;
                break;
            }
        }
    }
    c.lit(b"}")?;
    (c.i == line.len()).then(|| {
        (
            CaptureRecord {
                k,
                reference,
                sensors,
                extra: serde_json::Map::new(),
            },
            deferred,
        )
    })
}

/// The value of eight ASCII digits, or `None` where any byte is not one:
/// the bytes as one little-endian word, checked and combined in pairs,
/// fours and eights (three multiplications instead of eight).
fn eight_digits(bytes: &[u8]) -> Option<u64> {
    let word = u64::from_le_bytes(bytes.try_into().ok()?);
    // Every byte 0x30..=0x39: its high nibble 3, and 6 more does not carry
    // into the high nibble.
    let all_digits = (word & 0xF0F0_F0F0_F0F0_F0F0) == 0x3030_3030_3030_3030
        && (word.wrapping_add(0x0606_0606_0606_0606) & 0xF0F0_F0F0_F0F0_F0F0)
            == 0x3030_3030_3030_3030;
    if !all_digits {
        return None;
    }
    let d = word - 0x3030_3030_3030_3030;
    // Byte k holds digit k (the first in the lowest byte): pairs, then
    // fours, then the eight.
    let pairs = (d * 10 + (d >> 8)) & 0x00FF_00FF_00FF_00FF;
    let fours = (pairs * 100 + (pairs >> 16)) & 0x0000_FFFF_0000_FFFF;
    Some((fours * 10_000 + (fours >> 32)) & 0xFFFF_FFFF)
}

/// What [`Cursor::plain`] read.
enum Plain {
    /// The number's value, exactly converted.
    Exact(f64),
    /// A number without exponent, the cursor at its end, to be converted.
    Digits,
    /// Anything else (an exponent, damage), the cursor unmoved.
    Other,
}

struct Cursor<'a> {
    b: &'a [u8],
    s: &'a str,
    i: usize,
}

impl Cursor<'_> {
    #[inline]
    fn lit(&mut self, s: &[u8]) -> Option<()> {
        // Byte by byte: the literals are short, and a call of `memcmp` for
        // each one costs more than comparing them.
        let here = self.b.get(self.i..self.i + s.len())?;
        if here.iter().zip(s).all(|(a, b)| a == b) {
            self.i += s.len();
            Some(())
        } else {
            None
        }
    }

    /// The line from `from` to the cursor.
    fn text(&self, from: usize) -> Option<&str> {
        self.s.get(from..self.i)
    }

    fn peek(&self) -> Option<u8> {
        self.b.get(self.i).copied()
    }

    fn digits(&mut self) -> usize {
        // Over the slice, not byte by byte through `peek`: a number's
        // digits are most of a line.
        let rest = self.b.get(self.i..).unwrap_or_default();
        let mut n = 0;
        while rest.get(n..n + 8).and_then(eight_digits).is_some() {
            n += 8;
        }
        n += rest[n..].iter().take_while(|b| b.is_ascii_digit()).count();
        self.i += n;
        n
    }

    /// A JSON integer without sign, fraction or exponent.
    fn uint(&mut self) -> Option<u64> {
        let from = self.i;
        let n = self.digits();
        if n == 0 || (n > 1 && self.b[from] == b'0') {
            return None;
        }
        self.text(from)?.parse().ok()
    }

    /// A JSON number as a finite `f64`.
    fn num(&mut self) -> Option<f64> {
        let from = self.i;
        match self.plain() {
            Plain::Exact(v) => return Some(v),
            Plain::Digits => {
                let v: f64 = self.text(from)?.parse().ok()?;
                return v.is_finite().then_some(v);
            }
            Plain::Other => {}
        }
        self.scan()?;
        let v: f64 = self.text(from)?.parse().ok()?;
        v.is_finite().then_some(v)
    }

    /// A number without exponent in one pass: its value where its digits,
    /// read as an integer `m`, are at most 2^53 with at most 22 of them
    /// decimals (`m / 10^decimals` is then one division of two exact
    /// `f64`, correctly rounded: Clinger's fast path, the value the full
    /// conversion gives; about half of a capture's numbers), else where it
    /// ends, its grammar checked.
    fn plain(&mut self) -> Plain {
        const POW10: [f64; 23] = [
            1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15,
            1e16, 1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
        ];
        let b = self.b;
        let mut i = self.i;
        let negative = b.get(i) == Some(&b'-');
        if negative {
            i += 1;
        }
        // Past 19 digits `m` wraps: it is then not used.
        let mut m: u64 = 0;
        let mut digits = |i: &mut usize| {
            let from = *i;
            // Eight digits at a time where eight follow: a decimal part is
            // mostly sixteen or seventeen digits.
            while let Some(eight) = b.get(*i..*i + 8).and_then(eight_digits) {
                m = m.wrapping_mul(100_000_000).wrapping_add(eight);
                *i += 8;
            }
            while let Some(&d) = b.get(*i).filter(|d| d.is_ascii_digit()) {
                m = m.wrapping_mul(10).wrapping_add(u64::from(d - b'0'));
                *i += 1;
            }
            *i - from
        };
        let int = i;
        let whole = digits(&mut i);
        if whole == 0 || (whole > 1 && b[int] == b'0') {
            return Plain::Other;
        }
        let mut decimals = 0;
        if b.get(i) == Some(&b'.') {
            i += 1;
            decimals = digits(&mut i);
            if decimals == 0 {
                return Plain::Other;
            }
        }
        // An exponent, or more integer digits than a finite `f64` has.
        if matches!(b.get(i), Some(b'e' | b'E')) || whole > 308 {
            return Plain::Other;
        }
        self.i = i;
        if whole + decimals <= 19 && m <= 1 << 53 && decimals <= 22 {
            let v = m as f64 / POW10[decimals];
            Plain::Exact(if negative { -v } else { v })
        } else {
            Plain::Digits
        }
    }

    /// A JSON number that is a finite `f64`, not converted where its form
    /// shows that (no exponent, at most 308 integer digits): 0 then.
    fn finite(&mut self) -> Option<f64> {
        let from = self.i;
        if self.scan()? {
            self.i = from;
            self.num()
        } else {
            Some(0.0)
        }
    }

    /// Past a JSON number; whether it may not be a finite `f64` (an
    /// exponent, or more than 308 integer digits).
    fn scan(&mut self) -> Option<bool> {
        if self.peek() == Some(b'-') {
            self.i += 1;
        }
        let int = self.i;
        let n = self.digits();
        if n == 0 || (n > 1 && self.b[int] == b'0') {
            return None;
        }
        if self.peek() == Some(b'.') {
            self.i += 1;
            if self.digits() == 0 {
                return None;
            }
        }
        if matches!(self.peek(), Some(b'e' | b'E')) {
            self.i += 1;
            if matches!(self.peek(), Some(b'+' | b'-')) {
                self.i += 1;
            }
            if self.digits() == 0 {
                return None;
            }
            return Some(true);
        }
        Some(n > 308)
    }

    fn nums<const N: usize>(&mut self) -> Option<[f64; N]> {
        self.nums_with(Cursor::num)
    }

    fn nums_with<const N: usize>(&mut self, num: fn(&mut Self) -> Option<f64>) -> Option<[f64; N]> {
        self.lit(b"[")?;
        let mut out = [0.0; N];
        for (j, v) in out.iter_mut().enumerate() {
            if j > 0 {
                self.lit(b",")?;
            }
            *v = num(self)?;
        }
        self.lit(b"]")?;
        Some(out)
    }

    /// The reference, its numbers read by `num`.
    fn reference(&mut self, num: fn(&mut Self) -> Option<f64>) -> Option<Reference> {
        self.lit(b"{\"position_m\":")?;
        let position_m = self.nums_with::<3>(num)?;
        self.lit(b",\"elevation_rad\":")?;
        let elevation_rad = num(self)?;
        self.lit(b",\"azimuth_rad\":")?;
        let azimuth_rad = num(self)?;
        self.lit(b",\"prisms_m\":[")?;
        let a = self.nums_with::<3>(num)?;
        self.lit(b",")?;
        let b = self.nums_with::<3>(num)?;
        self.lit(b",")?;
        let c = self.nums_with::<3>(num)?;
        self.lit(b"]}")?;
        Some(Reference {
            position_m,
            elevation_rad,
            azimuth_rad,
            prisms_m: [a, b, c],
        })
    }

    fn sensor(&mut self) -> Option<SensorReading> {
        self.lit(b"{\"address\":")?;
        let address = SensorAddress(u8::try_from(self.uint()?).ok()?);
        self.lit(b",\"v_rx\":[")?;
        let x = self.nums::<2>()?;
        self.lit(b",")?;
        let y = self.nums::<2>()?;
        self.lit(b",")?;
        let z = self.nums::<2>()?;
        self.lit(b"],\"path\":[")?;
        let mut path = [SignalPath::Amp; 3];
        for (j, p) in path.iter_mut().enumerate() {
            if j > 0 {
                self.lit(b",")?;
            }
            *p = if self.lit(b"\"amp\"").is_some() {
                SignalPath::Amp
            } else {
                self.lit(b"\"at\"")?;
                SignalPath::At
            };
        }
        self.lit(b"],\"saturated\":[")?;
        let mut saturated = [false; 3];
        for (j, s) in saturated.iter_mut().enumerate() {
            if j > 0 {
                self.lit(b",")?;
            }
            *s = if self.lit(b"true").is_some() {
                true
            } else {
                self.lit(b"false")?;
                false
            };
        }
        self.lit(b"]}")?;
        Some(SensorReading {
            address,
            v_rx: [x, y, z],
            path,
            saturated,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn finite() -> impl Strategy<Value = f64> {
        prop_oneof![
            any::<f64>().prop_filter("finite", |v| v.is_finite()),
            -10.0f64..10.0,
            Just(0.0),
            Just(-0.0),
            Just(1e-300),
            Just(f64::MIN_POSITIVE / 4.0),
        ]
    }

    fn reading() -> impl Strategy<Value = SensorReading> {
        (
            any::<u8>(),
            proptest::array::uniform3(proptest::array::uniform2(finite())),
            proptest::array::uniform3(prop_oneof![Just(SignalPath::Amp), Just(SignalPath::At)]),
            proptest::array::uniform3(any::<bool>()),
        )
            .prop_map(|(a, v_rx, path, saturated)| SensorReading {
                address: SensorAddress(a),
                v_rx,
                path,
                saturated,
            })
    }

    fn record() -> impl Strategy<Value = CaptureRecord> {
        let reference = (
            proptest::array::uniform3(finite()),
            finite(),
            finite(),
            proptest::array::uniform3(proptest::array::uniform3(finite())),
        )
            .prop_map(|(position_m, e, a, prisms_m)| Reference {
                position_m,
                elevation_rad: e,
                azimuth_rad: a,
                prisms_m,
            });
        (
            any::<u32>(),
            proptest::option::of(reference),
            proptest::collection::vec(reading(), 0..9),
        )
            .prop_map(|(k, reference, sensors)| CaptureRecord {
                k,
                reference,
                sensors,
                extra: serde_json::Map::new(),
            })
    }

    proptest! {
        /// Eight digits at a time read as one at a time reads them, and
        /// anything with a byte that is not a digit refused.
        #[test]
        fn eight_digits_are_read_as_one_by_one(bytes in proptest::array::uniform8(prop_oneof![b'0'..=b'9', any::<u8>()])) {
            let naive = bytes
                .iter()
                .try_fold(0u64, |m, b| b.is_ascii_digit().then(|| m * 10 + u64::from(b - b'0')));
            prop_assert_eq!(eight_digits(&bytes), naive);
        }
    }

    fn general(line: &[u8]) -> Option<CaptureRecord> {
        serde_json::from_slice(line).ok()
    }

    proptest! {
        /// Every written record reads back the same, bit for bit.
        #[test]
        fn written_records_read_as_the_general_parser_reads_them(r in record()) {
            let line = serde_json::to_string(&r).unwrap();
            let quick = parse(line.as_bytes());
            prop_assert!(quick.is_some(), "{}", line);
            let quick = quick.unwrap();
            prop_assert_eq!(&quick, &general(line.as_bytes()).unwrap());
            for (a, b) in quick.sensors.iter().zip(&r.sensors) {
                for (x, y) in a.v_rx.iter().flatten().zip(b.v_rx.iter().flatten()) {
                    prop_assert_eq!(x.to_bits(), y.to_bits());
                }
            }
        }

        /// A deferred reference is the reference, and a line is deferred
        /// exactly where it is read.
        #[test]
        fn a_deferred_reference_reads_as_the_reference(r in record()) {
            let line = serde_json::to_string(&r).unwrap();
            let (mut quick, at) = parse_deferred(line.as_bytes()).unwrap();
            prop_assert_eq!(at.is_some(), r.reference.is_some());
            quick.reference = at.map(|at| reference(&line.as_bytes()[at]).unwrap());
            prop_assert_eq!(Some(quick), parse(line.as_bytes()));
        }

        /// A changed line is read as the general parser reads it, or left
        /// to it: never read differently.
        #[test]
        fn a_changed_line_is_never_read_differently(
            r in record(),
            at in any::<prop::sample::Index>(),
            edit in prop_oneof![
                Just(None),
                any::<u8>().prop_map(Some),
                prop::sample::select(b"0123456789-+.eE,:[]{}\" ntf".to_vec()).prop_map(Some),
            ],
        ) {
            let mut line = serde_json::to_string(&r).unwrap().into_bytes();
            let i = at.index(line.len());
            match edit {
                None => { line.remove(i); }
                Some(b) => line[i] = b,
            }
            if let Some(quick) = parse(&line) {
                prop_assert_eq!(Some(quick), general(&line));
            }
            prop_assert_eq!(parse_deferred(&line).is_some(), parse(&line).is_some());
        }
    }

    #[test]
    fn other_forms_are_left_to_the_general_parser() {
        let line = br#"{"k":1,"reference":null,"sensors":[]}"#;
        assert!(parse(line).is_some());
        for other in [
            &br#"{"k": 1,"reference":null,"sensors":[]}"#[..],
            br#"{"k":1,"reference":null,"sensors":[],"missing":[3]}"#,
            br#"{"k":01,"reference":null,"sensors":[]}"#,
            br#"{"k":1.0,"reference":null,"sensors":[]}"#,
            br#"{"k":1,"reference":null,"sensors":[]} "#,
            br#"{"k":4294967296,"reference":null,"sensors":[]}"#,
        ] {
            assert!(parse(other).is_none(), "{}", String::from_utf8_lossy(other));
        }
        let big = br#"{"k":1,"reference":{"position_m":[1e400,0,0],"elevation_rad":0,"azimuth_rad":0,"prisms_m":[[0,0,0],[0,0,0],[0,0,0]]},"sensors":[]}"#;
        assert!(parse(big).is_none());
        assert!(parse_deferred(big).is_none());
        let long = format!(
            r#"{{"k":1,"reference":{{"position_m":[{},0,0],"elevation_rad":0,"azimuth_rad":0,"prisms_m":[[0,0,0],[0,0,0],[0,0,0]]}},"sensors":[]}}"#,
            "9".repeat(400)
        );
        assert!(parse(long.as_bytes()).is_none());
        assert!(parse_deferred(long.as_bytes()).is_none());
    }
}
