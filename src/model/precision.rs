//! Compute precision of convolutions: bf16 on CPUs with AMX or AVX512-BF16 (about five
//! times faster than fp32 there, with channels-last memory), fp32 elsewhere. Master weights, Adam's
//! state, BatchNorm, the losses, view synthesis and Sinkhorn stay fp32; only [`Conv2d`]'s
//! arithmetic changes, so the choice lives in one place.
//!
//! [`Conv2d`]: super::layers::Conv2d
use serde::{Deserialize, Serialize};
use std::cell::Cell;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    Fp32,
    Bf16,
}

thread_local! {
    static CURRENT: Cell<Precision> = const { Cell::new(Precision::Fp32) };
}

/// The precision convolutions on this thread run in (fp32 unless set).
pub fn current() -> Precision {
    CURRENT.with(|c| c.get())
}

/// Sets this thread's precision (the CLI does it once, at start).
pub fn set(p: Precision) {
    CURRENT.with(|c| c.set(p));
}

/// Runs `f` with precision `p` on this thread, then restores the previous one.
pub fn with<T>(p: Precision, f: impl FnOnce() -> T) -> T {
    let before = current();
    set(p);
    let out = f();
    set(before);
    out
}

/// bf16 where the CPU computes it natively (`amx_bf16` or `avx512_bf16` in /proc/cpuinfo), else fp32.
/// On CUDA the default stays fp32 (bf16 can be asked for).
pub fn detect_default(device: tch::Device) -> Precision {
    if device != tch::Device::Cpu {
        return Precision::Fp32;
    }
    let flags = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let native = flags
        .lines()
        .filter(|l| l.starts_with("flags"))
        .any(|l| l.split_whitespace().any(|f| f == "amx_bf16" || f == "avx512_bf16"));
    if native {
        Precision::Bf16
    } else {
        Precision::Fp32
    }
}
