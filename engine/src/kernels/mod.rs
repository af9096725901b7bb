//! The compute kernels under the networks and the matchers' hot loops, and the only code with
//! `unsafe`:
//! - [`matmul`]: the GEMM tiers (AMX-BF16 tile kernels, AVX512-BF16, fp32 `gemm`), detected
//!   once, with the bf16 implicit convolution GEMM the networks run on;
//! - [`simd`]: runtime SIMD dispatch (one portable function compiled for baseline / AVX2 /
//!   AVX-512, chosen by CPU detection).

pub mod matmul;
pub mod simd;
