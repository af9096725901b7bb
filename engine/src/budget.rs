//! One memory budget for every allocation whose size follows from the input (cost volumes,
//! dense descriptor maps, benchmark images): the size is computed in `u64` with saturating
//! arithmetic and compared with the budget *before* anything is allocated, so a huge image or
//! range is refused with a message instead of an abort or the OOM killer.
//!
//! The default budget bounds the whole process: a request must fit in it together with what
//! the process already holds (`VmRSS`). It is three quarters of the memory the kernel reports
//! as available when first asked (`MemAvailable` in `/proc/meminfo`), or 4 GiB where that
//! cannot be read; the CLI's `--memory-budget` replaces it with [`set_default`]. An explicit
//! budget (e.g. [`crate::matching::SgmConfig::max_memory_bytes`]) bounds that request alone.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::OnceLock;

use thiserror::Error;

/// A request over the budget: what it was, what it needs, what is allowed and what would fit.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("{what} needs {} MB, over the memory budget of {} MB{}{}", mb(*.needed), mb(*.budget), in_use_text(*.in_use), hint_text(.hint))]
pub struct OverBudget {
    pub what: String,
    pub needed: u64,
    pub budget: u64,
    /// What the process already held when the budget is the process's (0 otherwise).
    pub in_use: u64,
    /// What would fit, e.g. `--max-disp 192 would fit`; empty when nothing simple would.
    pub hint: String,
}

fn in_use_text(in_use: u64) -> String {
    if in_use == 0 {
        String::new()
    } else {
        format!(" with {} MB already in use", mb(in_use))
    }
}

fn hint_text(hint: &str) -> String {
    if hint.is_empty() {
        String::new()
    } else {
        format!(" ({hint})")
    }
}

/// Bytes as whole megabytes (rounded up, so a small request never shows as 0 MB).
pub fn mb(bytes: u64) -> u64 {
    bytes.div_ceil(1 << 20)
}

/// The product of `factors` in `u64`, saturating: a lying header cannot wrap it around.
pub fn bytes_of(factors: &[usize]) -> u64 {
    factors
        .iter()
        .fold(1u64, |b, &n| b.saturating_mul(n as u64))
}

/// 0 = not set: the machine-derived default applies.
static OVERRIDE: AtomicU64 = AtomicU64::new(0);

/// Replaces the default budget for this process (`--memory-budget`); 0 restores the
/// machine-derived one.
pub fn set_default(bytes: u64) {
    OVERRIDE.store(bytes, Ordering::Relaxed);
}

/// The budget used where a caller gives none: [`set_default`]'s, else three quarters of the
/// available memory at the first call, else 4 GiB.
pub fn default_bytes() -> u64 {
    match OVERRIDE.load(Ordering::Relaxed) {
        0 => machine_default(),
        b => b,
    }
}

fn machine_default() -> u64 {
    static MACHINE: OnceLock<u64> = OnceLock::new();
    *MACHINE.get_or_init(|| {
        std::fs::read_to_string("/proc/meminfo")
            .ok()
            .and_then(|s| available_kib(&s))
            .map_or(4 << 30, |kib| kib.saturating_mul(1024) / 4 * 3)
    })
}

/// `MemAvailable` of a `/proc/meminfo` text, in KiB.
fn available_kib(meminfo: &str) -> Option<u64> {
    meminfo.lines().find_map(|l| {
        let rest = l.strip_prefix("MemAvailable:")?;
        rest.split_whitespace().next()?.parse().ok()
    })
}

/// This process's resident memory now (`VmRSS` in `/proc/self/status`; 0 where unknown).
pub fn resident_bytes() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmRSS:"))?
                .split_whitespace()
                .next()?
                .parse::<u64>()
                .ok()
        })
        .map_or(0, |kib| kib.saturating_mul(1024))
}

/// What a new allocation may take under `budget`: all of an explicit budget, or the default
/// budget less what the process already holds (the default bounds the whole process), with
/// the amount in use (0 for an explicit budget).
pub fn available(budget: Option<u64>) -> (u64, u64) {
    match budget {
        Some(b) => (b, 0),
        None => {
            let in_use = resident_bytes();
            (default_bytes().saturating_sub(in_use), in_use)
        }
    }
}

/// Checks `needed` bytes of `what` against `budget`: an explicit one, or (`None`) the
/// default less what the process already holds.
pub fn check(what: &str, needed: u64, budget: Option<u64>, hint: &str) -> Result<(), OverBudget> {
    let (free, in_use) = available(budget);
    if needed > free {
        return Err(OverBudget {
            what: what.to_owned(),
            needed,
            budget: budget.unwrap_or_else(default_bytes),
            in_use,
            hint: hint.to_owned(),
        });
    }
    Ok(())
}

/// Parses a size such as `1500M`, `2G`, `2.5GB`, `800MB` or plain bytes (the CLI's
/// `--memory-budget`).
pub fn parse_size(s: &str) -> Result<u64, String> {
    let t = s.trim();
    let upper = t.to_ascii_uppercase();
    let digits = upper.trim_end_matches('B');
    let (num, unit) = match digits.chars().last() {
        Some('K') => (&digits[..digits.len() - 1], 1u64 << 10),
        Some('M') => (&digits[..digits.len() - 1], 1 << 20),
        Some('G') => (&digits[..digits.len() - 1], 1 << 30),
        Some('T') => (&digits[..digits.len() - 1], 1 << 40),
        _ => (digits, 1),
    };
    let v: f64 = num
        .trim()
        .parse()
        .map_err(|_| format!("'{s}' is not a size such as 1500M or 2G"))?;
    if !(v.is_finite() && v > 0.0) {
        return Err(format!("'{s}' must be a positive size"));
    }
    let bytes = v * unit as f64;
    if bytes >= u64::MAX as f64 {
        return Err(format!("'{s}' is too large"));
    }
    Ok(bytes as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_and_bad_ones_are_refused() {
        assert_eq!(parse_size("1500M"), Ok(1500 << 20));
        assert_eq!(parse_size("2G"), Ok(2 << 30));
        assert_eq!(parse_size("2gb"), Ok(2 << 30));
        assert_eq!(parse_size("1.5G"), Ok(3 << 29));
        assert_eq!(parse_size("4096"), Ok(4096));
        for bad in ["", "G", "-1G", "0", "lots", "1e400"] {
            assert!(parse_size(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn meminfo_is_read_and_requests_are_checked() {
        let text = "MemTotal:       24683536 kB\nMemAvailable:   21474152 kB\n";
        assert_eq!(available_kib(text), Some(21474152));
        assert_eq!(available_kib("MemTotal: 5 kB\n"), None);
        assert!(check("x", 10, Some(10), "").is_ok());
        let e = check("a 9x9 thing", 3 << 20, Some(1 << 20), "try less").expect_err("over");
        assert_eq!(
            e.to_string(),
            "a 9x9 thing needs 3 MB, over the memory budget of 1 MB (try less)"
        );
        assert_eq!(bytes_of(&[usize::MAX, usize::MAX, 3]), u64::MAX);
        assert!(default_bytes() > 0);
        assert!(resident_bytes() > 0, "Linux reports VmRSS");
        let (free, in_use) = available(None);
        assert!(in_use > 0 && free < default_bytes());
        let e = OverBudget {
            what: "x".into(),
            needed: 5 << 20,
            budget: 4 << 20,
            in_use: 3 << 20,
            hint: String::new(),
        };
        assert_eq!(
            e.to_string(),
            "x needs 5 MB, over the memory budget of 4 MB with 3 MB already in use"
        );
    }
}
