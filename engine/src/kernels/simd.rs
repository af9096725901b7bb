//! Runtime SIMD dispatch for hot loops written as plain, vectorisable Rust.
//!
//! The engine is built for the baseline target (x86-64 = SSE2 only) so that one binary runs on
//! every machine. [`multiversion!`] compiles one function body a second and a third time with
//! AVX2 and AVX-512BW enabled and picks the widest the CPU has when it is
//! called (`is_x86_feature_detected!`, cached by std). The code itself stays portable: the
//! compiler vectorises the same loops for each width. Other architectures get the baseline.
//! [`set_max_level`] caps the level (benchmarks: `sdc bench matcher --simd avx2`).

use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::OnceLock;

/// The instruction sets a multiversioned function can run with, narrowest first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Level {
    /// The build target's own features (SSE2 on x86-64).
    Baseline,
    /// AVX2 + POPCNT.
    Avx2,
    /// AVX-512 F/BW/VPOPCNTDQ + AVX2 + POPCNT.
    Avx512,
}

impl Level {
    /// All levels, narrowest first.
    pub const ALL: [Level; 3] = [Level::Baseline, Level::Avx2, Level::Avx512];

    /// `baseline`, `avx2` or `avx512`.
    pub fn name(self) -> &'static str {
        match self {
            Level::Baseline => "baseline",
            Level::Avx2 => "avx2",
            Level::Avx512 => "avx512",
        }
    }

    /// The level named `name` ([`Level::name`]), if any.
    pub fn from_name(name: &str) -> Option<Level> {
        Level::ALL.into_iter().find(|l| l.name() == name)
    }
}

/// The widest level this CPU supports.
pub fn detected() -> Level {
    static DETECTED: OnceLock<Level> = OnceLock::new();
    *DETECTED.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            let avx2 =
                std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("popcnt");
            if avx2
                && std::is_x86_feature_detected!("avx512f")
                && std::is_x86_feature_detected!("avx512bw")
                && std::is_x86_feature_detected!("avx512vpopcntdq")
            {
                return Level::Avx512;
            }
            if avx2 {
                return Level::Avx2;
            }
        }
        Level::Baseline
    })
}

static MAX_LEVEL: AtomicU8 = AtomicU8::new(Level::Avx512 as u8);

/// Caps the level every multiversioned function uses from now on (process-wide).
pub fn set_max_level(level: Level) {
    MAX_LEVEL.store(level as u8, Ordering::Relaxed);
}

/// The level multiversioned functions use: the detected one, capped by [`set_max_level`].
pub fn level() -> Level {
    let cap = match MAX_LEVEL.load(Ordering::Relaxed) {
        0 => Level::Baseline,
        1 => Level::Avx2,
        _ => Level::Avx512,
    };
    detected().min(cap)
}

/// `multiversion! { fn name, name_at(a: A, b: B) -> R { body } }` defines `name(a, b)`, which
/// runs `body` compiled for [`level`], and `name_at(level, a, b)`, which runs it at `level` or
/// the widest level below it the CPU supports (tests compare the levels). The body is one
/// `#[inline(always)]` function compiled inside each variant.
macro_rules! multiversion {
    (
        $(#[$meta:meta])*
        $vis:vis fn $name:ident, $at:ident($($arg:ident : $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block
    ) => {
        $(#[$meta])*
        #[allow(clippy::too_many_arguments)]
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            $at($crate::kernels::simd::level(), $($arg),*)
        }

        #[allow(clippy::too_many_arguments)]
        fn $at(level: $crate::kernels::simd::Level, $($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            #[allow(clippy::too_many_arguments)]
            fn body($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512bw,avx512vpopcntdq,avx2,popcnt")]
                #[allow(clippy::too_many_arguments)]
                fn wide($($arg: $ty),*) $(-> $ret)? {
                    body($($arg),*)
                }
                #[target_feature(enable = "avx2,popcnt")]
                #[allow(clippy::too_many_arguments)]
                fn with_avx2($($arg: $ty),*) $(-> $ret)? {
                    body($($arg),*)
                }
                match level.min($crate::kernels::simd::detected()) {
                    // SAFETY: the CPU supports every feature `wide` is compiled with.
                    #[allow(unsafe_code)]
                    $crate::kernels::simd::Level::Avx512 => return unsafe { wide($($arg),*) },
                    // SAFETY: the CPU supports every feature `with_avx2` is compiled with.
                    #[allow(unsafe_code)]
                    $crate::kernels::simd::Level::Avx2 => return unsafe { with_avx2($($arg),*) },
                    $crate::kernels::simd::Level::Baseline => {}
                }
            }
            #[cfg(not(target_arch = "x86_64"))]
            let _ = level;
            body($($arg),*)
        }
    };
}

pub(crate) use multiversion;

#[cfg(test)]
mod tests {
    use super::Level;

    #[test]
    fn names_round_trip_and_levels_are_ordered() {
        for l in Level::ALL {
            assert_eq!(Level::from_name(l.name()), Some(l));
        }
        assert_eq!(Level::from_name("sse9"), None);
        assert!(Level::Baseline < Level::Avx2 && Level::Avx2 < Level::Avx512);
        assert!(super::level() <= super::detected());
    }
}
