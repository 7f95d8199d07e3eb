//! Which build of the kernels runs: the levels (portable, avx2, fma), their choice per process
//! or thread, and `kernel_dispatch!`, which compiles a method once per level.

use std::fmt;
use std::str::FromStr;

/// Which build of the kernels runs. Chosen once per process (see [`kernels`]), or per thread
/// with [`with_kernels`] (the tests' way of running every level in one process).
///
/// Determinism holds per level and CPU feature set: the same level on the same CPU gives the same
/// numbers every time. The two *exact* levels give the same numbers as each other, bit for bit
/// (the policy file of a run does not depend on which of them trained it); `fma` does not, which
/// is why it is a level of its own and not a silent upgrade of `avx2`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Kernels {
    /// The kernels as written, compiled for the build's baseline target (SSE2 on x86-64).
    Portable,
    /// The same code compiled a second time with AVX2 enabled: wider vectors, no FMA, the same
    /// reduction order, so bit-identical to `Portable`.
    Avx2,
    /// AVX2 + fused multiply-add, more accumulators in the dot products and polynomial
    /// tanh / exp / softplus ([`fast`](super::fast)). Deterministic with itself; differs from the exact
    /// levels in the last bits, which training does not notice (tested by convergence).
    Fma,
}

impl Kernels {
    /// Every level, exact ones first.
    pub const ALL: [Kernels; 3] = [Kernels::Portable, Kernels::Avx2, Kernels::Fma];

    /// The name `ARA3C_KERNELS` takes.
    pub fn name(self) -> &'static str {
        match self {
            Kernels::Portable => "portable",
            Kernels::Avx2 => "avx2",
            Kernels::Fma => "fma",
        }
    }

    /// Whether this CPU can run the level.
    pub fn available(self) -> bool {
        match self {
            Kernels::Portable => true,
            #[cfg(target_arch = "x86_64")]
            Kernels::Avx2 => std::arch::is_x86_feature_detected!("avx2"),
            #[cfg(target_arch = "x86_64")]
            Kernels::Fma => {
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// Whether the level gives the portable kernels' numbers bit for bit.
    pub fn exact(self) -> bool {
        !matches!(self, Kernels::Fma)
    }

    /// The levels this CPU can run.
    pub fn available_levels() -> Vec<Kernels> {
        Kernels::ALL.into_iter().filter(|k| k.available()).collect()
    }

    /// The level used when nothing is asked for: the fastest this CPU runs (measured:
    /// docs/performance.md).
    pub fn default_level() -> Kernels {
        [Kernels::Fma, Kernels::Avx2]
            .into_iter()
            .find(|k| k.available())
            .unwrap_or(Kernels::Portable)
    }

    /// The level from the environment: `ARA3C_KERNELS=portable|avx2|fma`, else
    /// `ARA3C_NO_SIMD` (set: portable; the older switch), else [`Kernels::default_level`].
    /// A name this CPU cannot run, or an unknown one, is an error.
    pub fn from_env() -> Result<Kernels, String> {
        if let Some(v) = std::env::var_os("ARA3C_KERNELS") {
            let v = v.to_string_lossy();
            let k: Kernels = v.parse()?;
            return if k.available() {
                Ok(k)
            } else {
                Err(format!(
                    "ARA3C_KERNELS={v}: this CPU cannot run the {v} kernels"
                ))
            };
        }
        if std::env::var_os("ARA3C_NO_SIMD").is_some() {
            return Ok(Kernels::Portable);
        }
        Ok(Kernels::default_level())
    }
}

impl fmt::Display for Kernels {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Kernels {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim();
        Kernels::ALL
            .into_iter()
            .find(|k| k.name().eq_ignore_ascii_case(t))
            .ok_or_else(|| format!("unknown kernels '{s}': valid choices are portable, avx2, fma"))
    }
}

thread_local! {
    static KERNELS_OVERRIDE: std::cell::Cell<Option<Kernels>> = const { std::cell::Cell::new(None) };
}

/// The level the kernels run at on this thread: a [`with_kernels`] override, else the process's
/// level, read from the environment once ([`Kernels::from_env`]). A bad `ARA3C_KERNELS` is
/// reported once on standard error and the default level runs: the kernels cannot return an
/// error, and `ara3c` checks the variable up front ([`check_kernels_env`]) so that it never gets here.
#[inline]
pub fn kernels() -> Kernels {
    if let Some(k) = KERNELS_OVERRIDE.with(|o| o.get()) {
        return k;
    }
    static LEVEL: std::sync::OnceLock<Kernels> = std::sync::OnceLock::new();
    *LEVEL.get_or_init(|| {
        Kernels::from_env().unwrap_or_else(|e| {
            eprintln!(
                "warning: {e}; using the {} kernels",
                Kernels::default_level()
            );
            Kernels::default_level()
        })
    })
}

/// Checks `ARA3C_KERNELS` / `ARA3C_NO_SIMD`, so that a command can refuse a bad value in one line
/// before it trains.
pub fn check_kernels_env() -> Result<Kernels, String> {
    Kernels::from_env()
}

/// Runs `f` with the kernels of this thread at `level` (threads it spawns are not affected).
/// Panics if the CPU cannot run `level`.
pub fn with_kernels<R>(level: Kernels, f: impl FnOnce() -> R) -> R {
    assert!(level.available(), "this CPU cannot run the {level} kernels");
    struct Restore(Option<Kernels>);
    impl Drop for Restore {
        fn drop(&mut self) {
            KERNELS_OVERRIDE.with(|o| o.set(self.0));
        }
    }
    let _restore = Restore(KERNELS_OVERRIDE.with(|o| o.replace(Some(level))));
    f()
}

/// Whether the AVX2 builds of the kernels run (the `avx2` or `fma` level).
#[inline]
pub fn use_avx2() -> bool {
    kernels() != Kernels::Portable
}

/// Defines a method `$name` that runs `$imp` at the level [`kernels`] says: `$imp::<false>` as
/// written (portable), compiled for AVX2 (`$avx`, the same numbers: no FMA is enabled and every
/// reduction has a fixed order), or `$imp::<true>` compiled for AVX2 + FMA (`$fma`). The const
/// parameter tells the kernels whether to fuse (`madd` in `kernels.rs`).
macro_rules! kernel_dispatch {
    ($(#[$doc:meta])* $vis:vis fn $name:ident / $avx:ident / $fma:ident / $imp:ident
        $(<$T:ident: $bound:path>)? (&mut $s:ident $(, $arg:ident: $ty:ty)* $(,)?) $(-> $ret:ty)?) => {
        kernel_dispatch!(@emit [$(#[$doc])*] [$vis] $name $avx $fma $imp [$($T: $bound)?] [$($T)?]
            [&mut $s] $s [$($arg: $ty),*] [$($ret)?]);
    };
    ($(#[$doc:meta])* $vis:vis fn $name:ident / $avx:ident / $fma:ident / $imp:ident
        $(<$T:ident: $bound:path>)? (&$s:ident $(, $arg:ident: $ty:ty)* $(,)?) $(-> $ret:ty)?) => {
        kernel_dispatch!(@emit [$(#[$doc])*] [$vis] $name $avx $fma $imp [$($T: $bound)?] [$($T)?]
            [&$s] $s [$($arg: $ty),*] [$($ret)?]);
    };
    (@emit [$($doc:tt)*] [$($vis:tt)*] $name:ident $avx:ident $fma:ident $imp:ident
        [$($gen:tt)*] [$($garg:ident)?] [$($recv:tt)*] $s:ident [$($arg:ident: $ty:ty),*]
        [$($ret:ty)?]) => {
        $($doc)*
        $($vis)* fn $name <$($gen)*> ($($recv)* $(, $arg: $ty)*) $(-> $ret)? {
            match $crate::nn::dispatch::kernels() {
                #[cfg(target_arch = "x86_64")]
                // SAFETY: the level is only ever one the CPU runs (`Kernels::available`, checked
                // by `Kernels::from_env` and `with_kernels`), and Avx2 needs AVX2.
                $crate::nn::dispatch::Kernels::Avx2 => unsafe { $s.$avx($($arg),*) },
                #[cfg(target_arch = "x86_64")]
                // SAFETY: as above; Fma needs AVX2 and FMA.
                $crate::nn::dispatch::Kernels::Fma => unsafe { $s.$fma($($arg),*) },
                _ => $s.$imp::<$($garg,)? false>($($arg),*),
            }
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        unsafe fn $avx <$($gen)*> ($($recv)* $(, $arg: $ty)*) $(-> $ret)? {
            $s.$imp::<$($garg,)? false>($($arg),*)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        unsafe fn $fma <$($gen)*> ($($recv)* $(, $arg: $ty)*) $(-> $ret)? {
            $s.$imp::<$($garg,)? true>($($arg),*)
        }
    };
}
pub(crate) use kernel_dispatch;
