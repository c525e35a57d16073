//! Civil dates without a date crate: days since 1970-01-01 (H. Hinnant's algorithms), read
//! from and written as `YYYY-MM-DD`. Used by session.toml's `date`, the fleet's tables and time
//! axes, and watch.log's times.

/// Days since 1970-01-01 of a civil date (`days_from_civil`).
pub fn days_from_civil(y: i64, m: u32, d: u32) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (i64::from(m) + 9) % 12;
    let doy = (153 * mp + 2) / 5 + i64::from(d) - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// The (year, month, day) of a day number (`civil_from_days`).
pub fn civil_from_days(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    // d in 1..=31 and m in 1..=12 by construction
    (y, m as u32, d as u32)
}

/// Days since 1970-01-01 of a `YYYY-MM-DD` date.
pub fn days_of(date: &str) -> Option<i64> {
    let mut it = date.splitn(3, '-');
    let y: i64 = it.next()?.parse().ok()?;
    let m: u32 = it.next()?.parse().ok()?;
    let d: u32 = it.next()?.parse().ok()?;
    ((1..=12).contains(&m) && (1..=31).contains(&d)).then(|| days_from_civil(y, m, d))
}

/// The `YYYY-MM-DD` of a day number.
pub fn date_of(days: i64) -> String {
    let (y, m, d) = civil_from_days(days);
    format!("{y:04}-{m:02}-{d:02}")
}

/// Today (UTC) as days since 1970-01-01.
pub fn today() -> i64 {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    (secs / 86_400) as i64
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Against Python's `datetime.date` (days since 1970-01-01): 2026-12-21, a leap year's
    /// March, a year before 1970 and the epoch itself.
    #[test]
    fn civil_dates_count_days_as_the_calendar_does() {
        assert_eq!(days_from_civil(2026, 12, 21), 20_808);
        assert_eq!(days_from_civil(2000, 3, 1), 11_017);
        assert_eq!(days_from_civil(1900, 2, 28), -25_509);
        assert_eq!(days_from_civil(1970, 1, 1), 0);
    }

    #[test]
    fn dates_round_trip_through_day_numbers() {
        for d in [
            "1970-01-01",
            "2000-02-29",
            "2026-12-21",
            "1999-12-31",
            "2400-03-01",
            "1900-02-28",
        ] {
            assert_eq!(date_of(days_of(d).unwrap()), d);
        }
        assert_eq!(days_of("2026-12-21"), Some(20_808));
        assert_eq!(days_of("2026-13-01"), None);
        assert_eq!(days_of("yesterday"), None);
    }
}
