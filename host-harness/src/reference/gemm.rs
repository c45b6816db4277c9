//! The one f32 matrix product of the float reference: a checked wrapper around
//! `matrixmultiply::sgemm` for dense row-major matrices.
//!
//! Single-threaded, so every element's summation order is fixed by the library's blocking
//! and independent of any thread count. This module does nothing but multiply.

/// `c[m x n] += a[m x k] * b[k x n]`, all row-major and contiguous.
///
/// # Panics
/// When a slice is shorter than its shape requires (a programming error in this crate, never
/// reachable from input data: callers size the buffers from the same numbers).
pub fn gemm_acc(m: usize, k: usize, n: usize, a: &[f32], b: &[f32], c: &mut [f32]) {
    assert!(
        a.len() >= m * k && b.len() >= k * n && c.len() >= m * n,
        "gemm shapes"
    );
    if m == 0 || n == 0 || k == 0 {
        return;
    }
    let (k_i, n_i) = (k as isize, n as isize);
    #[allow(unsafe_code)]
    // SAFETY: the assert above guarantees that `a` holds m*k, `b` k*n and `c` m*n elements,
    // and the strides (row-major, contiguous) address only elements inside those ranges;
    // `c` is a unique borrow, so it does not alias `a` or `b`.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            k_i,
            1,
            b.as_ptr(),
            n_i,
            1,
            1.0,
            c.as_mut_ptr(),
            n_i,
            1,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_naive() {
        let (m, k, n) = (7, 13, 5);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.11).cos()).collect();
        let mut c = vec![1.0f32; m * n];
        gemm_acc(m, k, n, &a, &b, &mut c);
        for i in 0..m {
            for j in 0..n {
                let r: f32 = 1.0 + (0..k).map(|p| a[i * k + p] * b[p * n + j]).sum::<f32>();
                assert!((c[i * n + j] - r).abs() < 1e-5);
            }
        }
    }
}
