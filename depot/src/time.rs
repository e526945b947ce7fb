//! Event times: the reports' RFC 3339 UTC times as nanoseconds since the
//! UNIX epoch, so that the database orders them as numbers.
//!
//! The text alone does not order: `…:01Z` sorts after `…:01.5Z` (`Z` is
//! above `.`), and sites may write different numbers of fraction digits.

/// Nanoseconds since the UNIX epoch of a UTC time as the schemas write it
/// (`2026-01-01T00:00:01.5Z`: date, `T`, time, an optional fraction of any
/// length, `Z`); `None` for anything else, including a day or hour that
/// does not exist. Digits past the ninth of the fraction are dropped.
pub(crate) fn parse_utc_ns(text: &str) -> Option<i64> {
    let b = text.as_bytes();
    if b.len() < 20 || b[4] != b'-' || b[7] != b'-' || b[10] != b'T' {
        return None;
    }
    if b[13] != b':' || b[16] != b':' || *b.last()? != b'Z' {
        return None;
    }
    let num = |from: usize, to: usize| -> Option<i64> {
        let s = text.get(from..to)?;
        s.bytes()
            .all(|c| c.is_ascii_digit())
            .then(|| s.parse().ok())?
    };
    let (year, month, day) = (num(0, 4)?, num(5, 7)?, num(8, 10)?);
    let (hour, minute, second) = (num(11, 13)?, num(14, 16)?, num(17, 19)?);
    if !(1..=12).contains(&month) || day < 1 || day > days_in_month(year, month) {
        return None;
    }
    if hour > 23 || minute > 59 || second > 59 {
        return None;
    }
    let fraction = &text[19..text.len() - 1];
    let nanos = match fraction.strip_prefix('.') {
        None if fraction.is_empty() => 0,
        Some(digits) if !digits.is_empty() && digits.bytes().all(|c| c.is_ascii_digit()) => {
            let nine: String = digits.chars().chain("000000000".chars()).take(9).collect();
            nine.parse::<i64>().ok()?
        }
        _ => return None,
    };
    let days = days_from_civil(year, month, day);
    let seconds = days * 86_400 + hour * 3600 + minute * 60 + second;
    seconds.checked_mul(1_000_000_000)?.checked_add(nanos)
}

/// The UTC year and month (1 to 12) of nanoseconds since the UNIX epoch.
pub(crate) fn month_of(ns: i64) -> (i64, i64) {
    let (y, m, _) = civil_from_days(ns.div_euclid(86_400_000_000_000));
    (y, m)
}

/// RFC 3339 UTC text of nanoseconds since the UNIX epoch, to the
/// millisecond (for messages to people, not for storage).
pub(crate) fn format_utc_ms(ns: i64) -> String {
    let seconds = ns.div_euclid(1_000_000_000);
    let ms = ns.rem_euclid(1_000_000_000) / 1_000_000;
    let (days, rest) = (seconds.div_euclid(86_400), seconds.rem_euclid(86_400));
    let (y, m, d) = civil_from_days(days);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}.{ms:03}Z",
        rest / 3600,
        rest / 60 % 60,
        rest % 60
    )
}

fn is_leap(y: i64) -> bool {
    (y % 4 == 0 && y % 100 != 0) || y % 400 == 0
}

fn days_in_month(y: i64, m: i64) -> i64 {
    match m {
        2 if is_leap(y) => 29,
        2 => 28,
        4 | 6 | 9 | 11 => 30,
        _ => 31,
    }
}

/// Days since 1970-01-01 of a proleptic Gregorian date (H. Hinnant's
/// `days_from_civil`).
pub(crate) fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// The inverse of [`days_from_civil`].
fn civil_from_days(z: i64) -> (i64, i64, i64) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    (yoe + era * 400 + i64::from(m <= 2), m, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_instants_parse_to_their_nanoseconds() {
        assert_eq!(parse_utc_ns("1970-01-01T00:00:00Z"), Some(0));
        assert_eq!(
            parse_utc_ns("2026-01-01T00:00:04.137255Z"),
            Some(1_767_225_604_137_255_000)
        );
        assert_eq!(
            parse_utc_ns("2000-02-29T00:00:00.5Z"),
            Some(951_782_400_500_000_000)
        );
        assert_eq!(
            parse_utc_ns("2026-01-01T00:00:00.1234567891Z"),
            Some(1_767_225_600_123_456_789)
        );
        assert_eq!(
            format_utc_ms(951_782_400_500_000_000),
            "2000-02-29T00:00:00.500Z"
        );
    }

    #[test]
    fn text_that_is_no_utc_time_is_refused() {
        for bad in [
            "",
            "2026-01-01",
            "2026-01-01T00:00:00",
            "2026-01-01T00:00:00+01:00",
            "2026-13-01T00:00:00Z",
            "2026-02-29T00:00:00Z",
            "2026-01-01T24:00:00Z",
            "2026-01-01T00:00:00.Z",
            "2026-01-01T00:00:0xZ",
            "2026-01-01 00:00:00Z",
        ] {
            assert_eq!(parse_utc_ns(bad), None, "{bad:?}");
        }
    }

    #[test]
    fn times_with_and_without_fractions_order_as_instants() {
        let whole = parse_utc_ns("2026-01-01T00:00:01Z");
        let half = parse_utc_ns("2026-01-01T00:00:01.5Z");
        assert!(whole < half);
    }
}
