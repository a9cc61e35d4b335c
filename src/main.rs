//! The `selfwire` binary: parse flags, call the library, print one error line,
//! pick the exit code (0 success, 1 a batch with failures, 2 bad input).

mod cli;

/// The system allocator, asking the kernel to back large blocks with
/// transparent huge pages (Linux, where they are offered on request:
/// `madvise` in /sys/kernel/mm/transparent_hugepage/enabled, Debian's
/// default). A field plane of a 2000 x 2000 lattice is 16 MB, and a
/// batched read sums a window of about 34 of its rows, each on its own
/// 4 KiB page: with 2 MiB pages the whole plane is eight TLB entries. A
/// 10,000-soma run took 84.8 and 87.6 s with huge pages against 101.0 and
/// 104.9 s without, alternated (seventh-session code, glibc's
/// `glibc.malloc.hugetlb` tunable doing the same advice).
#[cfg(all(target_os = "linux", target_env = "gnu"))]
mod huge {
    use std::alloc::{GlobalAlloc, Layout, System};

    /// A huge page, and the smallest block advised (only its aligned
    /// pages are, so a block advised has at most two partial pages left).
    const PAGE: usize = 2 << 20;
    const FROM: usize = PAGE;

    pub struct HugePages;

    /// The layout a block is allocated with: blocks of a huge page or more
    /// start on a huge-page boundary, so all their whole pages can be huge
    /// (a 4 MB plane would otherwise hold one aligned 2 MiB page, not two).
    fn fit(l: Layout) -> Layout {
        if l.size() >= FROM && l.align() < PAGE {
            // A power of two above the old alignment; the size is unchanged.
            Layout::from_size_align(l.size(), PAGE).unwrap_or(l)
        } else {
            l
        }
    }

    /// Advise the aligned huge pages inside `[p, p + n)`. Pages already
    /// touched keep their small pages; the block is fresh when it comes
    /// from the heap's top or a new mapping, as a large plane does.
    fn advise(p: *mut u8, n: usize) {
        if p.is_null() || n < FROM {
            return;
        }
        let a = (p as usize).next_multiple_of(PAGE);
        let b = (p as usize + n) / PAGE * PAGE;
        if b > a {
            // SAFETY: [a, b) lies inside the block just allocated; the
            // advice changes no contents and failure is harmless.
            unsafe { libc::madvise(a as *mut libc::c_void, b - a, libc::MADV_HUGEPAGE) };
        }
    }

    // SAFETY: every call is forwarded to `System` with the layout `fit`
    // gives, the same for a block's allocation and its release (it depends
    // only on the layout the caller passes, which GlobalAlloc requires to
    // match); `advise` does not touch the memory.
    unsafe impl GlobalAlloc for HugePages {
        unsafe fn alloc(&self, l: Layout) -> *mut u8 {
            let p = unsafe { System.alloc(fit(l)) };
            advise(p, l.size());
            p
        }
        unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
            if fit(l) == l {
                return unsafe { System.alloc_zeroed(l) };
            }
            // Over-aligned blocks are zeroed by hand (System would, before
            // the advice, on small pages): advise first, then touch.
            let p = unsafe { System.alloc(fit(l)) };
            advise(p, l.size());
            if !p.is_null() {
                unsafe { std::ptr::write_bytes(p, 0, l.size()) };
            }
            p
        }
        unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
            unsafe { System.dealloc(p, fit(l)) }
        }
        unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
            // SAFETY: the caller guarantees that `n`, rounded up to the
            // alignment, does not overflow isize.
            let new = unsafe { Layout::from_size_align_unchecked(n, l.align()) };
            if fit(l) == l && fit(new) == new {
                return unsafe { System.realloc(p, l, n) };
            }
            // A huge-page-aligned block on either side: System would move
            // it anyway (over-aligned blocks are not resized in place), but
            // would copy into the new block before the advice.
            let q = unsafe { self.alloc(new) };
            if !q.is_null() {
                unsafe {
                    std::ptr::copy_nonoverlapping(p, q, l.size().min(n));
                    self.dealloc(p, l);
                }
            }
            q
        }
    }
}

#[cfg(all(target_os = "linux", target_env = "gnu"))]
#[global_allocator]
static ALLOC: huge::HugePages = huge::HugePages;

fn main() {
    // Rust ignores SIGPIPE, which turns a reader that went away (`| head`)
    // into a panic in println!; the default action ends the process quietly.
    #[cfg(unix)]
    // SAFETY: called first thing, before any thread exists; SIG_DFL is a
    // valid disposition for SIGPIPE.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    // glibc serves blocks above its mmap threshold (128 KiB at first,
    // adapting upwards) with fresh mappings and returns freed heap tops to
    // the kernel: every image-sized plane of a segmentation (16 MB at 2048 x
    // 2048) was then a new mapping whose pages faulted and were zeroed on
    // first touch, several times per image. Keeping planes up to 32 MiB
    // (glibc's ceiling for this setting) on the heap and not trimming it
    // reuses their pages; peak memory is unchanged, memory freed late in a
    // run is returned at exit.
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters; called before any
    // thread exists.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
    // A mistyped SELFWIRE_SIMD would silently run the default paths.
    if let Err(v) = selfwire::simd::parse_cap(std::env::var(selfwire::simd::ENV).ok().as_deref()) {
        eprintln!("selfwire: error: {}={v:?}: expected portable, avx2 or avx512", selfwire::simd::ENV);
        std::process::exit(2);
    }
    let code = match cli::run() {
        Ok(code) => code,
        Err(e) => {
            // Library errors are already one line naming the file and the
            // problem, and include their source; a cause whose text the
            // message already holds is not repeated.
            let mut msg = String::new();
            for c in e.chain() {
                let s = c.to_string();
                if !msg.contains(&s) {
                    if !msg.is_empty() {
                        msg.push_str(": ");
                    }
                    msg.push_str(&s);
                }
            }
            eprintln!("selfwire: error: {msg}");
            2
        }
    };
    std::process::exit(code);
}
