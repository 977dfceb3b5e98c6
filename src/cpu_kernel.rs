//! What the hand-written CPU kernels (`loss/fused.rs`, `model/plan/propagation.rs`) share: reusable
//! scratch buffers, a parallel map on libtorch's thread count, and dispatch to an AVX2/FMA build of a
//! function.
use std::ops::{Deref, DerefMut};
use std::sync::Mutex;

/// Buffers handed back by dropped [`Scratch`]es, for the next kernel run to reuse.
static POOL: Mutex<Vec<Vec<f32>>> = Mutex::new(Vec::new());
/// At most this many idle buffers are kept (a fused loss step holds about 50 at once).
const POOL_LIMIT: usize = 64;

/// A float buffer from a process-wide pool, returned to it on drop. A kernel that runs at every
/// step otherwise allocates megabytes anew each time, and glibc serves such blocks with fresh
/// pages that fault in and are cleared: that made the fused loss slower than libtorch's ops.
/// The contents are whatever the last user left: kernels write every element before reading it.
pub struct Scratch(Vec<f32>);

impl Scratch {
    pub fn new(len: usize) -> Self {
        let mut v = POOL.lock().ok().and_then(|mut pool| pool.pop()).unwrap_or_default();
        if v.len() < len {
            v.resize(len, 0.0);
        }
        v.truncate(len);
        Scratch(v)
    }

    /// A buffer holding `value` everywhere.
    pub fn filled(len: usize, value: f32) -> Self {
        let mut s = Scratch::new(len);
        s.fill(value);
        s
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if let Ok(mut pool) = POOL.lock() {
            if pool.len() < POOL_LIMIT {
                pool.push(std::mem::take(&mut self.0));
            }
        }
    }
}

impl Deref for Scratch {
    type Target = [f32];
    fn deref(&self) -> &[f32] {
        &self.0
    }
}

impl DerefMut for Scratch {
    fn deref_mut(&mut self) -> &mut [f32] {
        &mut self.0
    }
}

/// `f` on every element of `items`, in order, on up to libtorch's thread count of scoped threads.
pub fn parallel_map<T: Send, R: Send>(items: Vec<T>, f: impl Fn(T) -> R + Sync) -> Vec<R> {
    let threads = (tch::get_num_threads().max(1) as usize).min(items.len());
    if threads <= 1 {
        return items.into_iter().map(f).collect();
    }
    let per = items.len().div_ceil(threads);
    let mut chunks: Vec<Vec<T>> = Vec::new();
    for (i, item) in items.into_iter().enumerate() {
        if i % per == 0 {
            chunks.push(Vec::new());
        }
        chunks.last_mut().expect("a chunk was pushed").push(item);
    }
    let f = &f;
    std::thread::scope(|scope| {
        let handles: Vec<_> =
            chunks.into_iter().map(|chunk| scope.spawn(move || chunk.into_iter().map(f).collect::<Vec<R>>())).collect();
        handles.into_iter().flat_map(|h| h.join().expect("a kernel worker panicked")).collect()
    })
}

/// Defines `$name`, which runs `$body` compiled for AVX2 and FMA (8 lanes, fused multiply-add)
/// where the CPU has them, and as built (plain x86-64, SSE2) elsewhere. `$body` should be
/// `#[inline(always)]` and keep its loops out of closures, so they are compiled inside `$fast`.
macro_rules! with_avx2 {
    ($name:ident, $fast:ident, $body:ident, ($($arg:ident: $ty:ty),*) -> $ret:ty) => {
        fn $name($($arg: $ty),*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU has the features the function is compiled for.
                return unsafe { $fast($($arg),*) };
            }
            $body($($arg),*)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        unsafe fn $fast($($arg: $ty),*) -> $ret {
            $body($($arg),*)
        }
    };
}
pub(crate) use with_avx2;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parallel_map_keeps_order_and_scratch_has_the_asked_length() {
        let out = parallel_map((0..11).collect(), |i: usize| i * i);
        assert_eq!(out, (0..11).map(|i| i * i).collect::<Vec<_>>());
        drop(Scratch::filled(100, 1.0));
        let s = Scratch::filled(7, 2.5);
        assert_eq!(&s[..], &[2.5; 7]);
    }
}
