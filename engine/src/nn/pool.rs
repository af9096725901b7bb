//! [`Pool`]: large activation buffers kept and reused instead of freshly mapped per call.

use std::sync::Mutex;

use rayon::prelude::*;

/// Buffers reused from call to call (training steps, dense forwards). A fresh large allocation
/// is mapped lazily by the OS: the first write to each of its pages faults, and where the page
/// was read first (an accumulating kernel) the fault copies the shared zero page and flushes
/// the other cores' TLBs, which cost about a third of an SDC training step (measured with
/// `perf`). A reused buffer is only cleared, in parallel.
#[derive(Debug)]
pub struct Pool {
    f32s: Mutex<Vec<Vec<f32>>>,
    u16s: Mutex<Vec<Vec<u16>>>,
    /// Buffers of one type kept at most (the largest ones).
    max_buffers: usize,
}

impl Default for Pool {
    fn default() -> Self {
        Self::keeping(POOL_BUFFERS)
    }
}

/// A copy starts empty, with the same cap.
impl Clone for Pool {
    fn clone(&self) -> Self {
        Self::keeping(self.max_buffers)
    }
}

/// Element types the [`Pool`] keeps.
pub trait Pooled: Copy + Default + Send + Sync + 'static {
    #[doc(hidden)]
    fn list(pool: &Pool) -> &Mutex<Vec<Vec<Self>>>;
    /// A NaN: what [`Pool::take_stale`] fills buffers with in this crate's tests, so a read of
    /// an element the caller did not write shows in the results.
    #[doc(hidden)]
    const POISON: Self;
}

impl Pooled for f32 {
    const POISON: Self = f32::NAN;
    fn list(pool: &Pool) -> &Mutex<Vec<Vec<Self>>> {
        &pool.f32s
    }
}

impl Pooled for u16 {
    /// A bf16 NaN.
    const POISON: Self = 0x7FC0;
    fn list(pool: &Pool) -> &Mutex<Vec<Vec<Self>>> {
        &pool.u16s
    }
}

/// Buffers of one type the pool keeps at most (an SDC step has about 20 alive at once).
const POOL_BUFFERS: usize = 48;

impl Pool {
    /// A pool keeping at most `n` buffers of each type (a dense forward keeps 1, which bounds
    /// what it adds to its peak memory to one activation).
    pub fn keeping(n: usize) -> Self {
        Self {
            f32s: Mutex::default(),
            u16s: Mutex::default(),
            max_buffers: n,
        }
    }

    /// A buffer with capacity for at least `len` (the smallest kept one that fits, else the
    /// largest, grown), contents and length unspecified.
    pub fn take_any<T: Pooled>(&self, len: usize) -> Vec<T> {
        let mut list = T::list(self)
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let fit = list
            .iter()
            .enumerate()
            .filter(|(_, b)| b.capacity() >= len)
            .min_by_key(|(_, b)| b.capacity())
            .map(|(i, _)| i);
        let pick = fit.or_else(|| {
            list.iter()
                .enumerate()
                .max_by_key(|(_, b)| b.capacity())
                .map(|(i, _)| i)
        });
        let mut v = pick.map(|i| list.swap_remove(i)).unwrap_or_default();
        drop(list);
        if v.capacity() < len {
            v.reserve_exact(len - v.len());
        }
        v
    }

    /// `len` elements, stale: a reused buffer keeps its old contents (only an extension is
    /// zeroed), so the caller must write every element it later reads. Saves the clearing pass
    /// of [`Self::take`] where the caller writes everything anyway.
    pub fn take_stale<T: Pooled>(&self, len: usize) -> Vec<T> {
        let mut v = self.take_any::<T>(len);
        v.truncate(len);
        v.resize(len, T::default());
        if cfg!(test) {
            v.fill(T::POISON);
        }
        v
    }

    /// `len` zeros (cleared in parallel).
    pub fn take<T: Pooled>(&self, len: usize) -> Vec<T> {
        let mut v = self.take_any::<T>(len);
        v.truncate(len);
        v.par_chunks_mut(1 << 16).for_each(|c| c.fill(T::default()));
        v.resize(len, T::default());
        v
    }

    /// Keeps `v` for a later [`Self::take`].
    pub fn give<T: Pooled>(&self, v: Vec<T>) {
        if v.capacity() == 0 {
            return;
        }
        let mut list = T::list(self)
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if list.len() < self.max_buffers {
            list.push(v);
        } else if let Some(i) = (0..list.len()).min_by_key(|&i| list[i].capacity()) {
            // Full: keep the larger buffers.
            if list[i].capacity() < v.capacity() {
                list[i] = v;
            }
        }
    }
}
