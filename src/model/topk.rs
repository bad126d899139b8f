//! Which k of n values `torch.topk(largest=True)` selects on the CPU, ties included.
//!
//! The codebook's zero slots (reference_spec.md §2.8: "Tie-breaking among the exact zeros of the
//! zero slots follows `torch.topk`") give exactly equal scores, and which of them is selected
//! decides which rows of P receive gradient. ATen's CPU top-k (`TopKImpl.h`) puts (value, index)
//! pairs in a vector and calls `std::nth_element` (or `std::partial_sort` when k * 64 <= n) with
//! the comparator "x > y" on the values; the selected set is then whatever libstdc++'s
//! introselect leaves in the first k places. This module replays libstdc++'s algorithms step by
//! step so Rust selects the same set. Without ties any correct top-k gives the same set.

type Elem = (f32, usize);

fn greater(x: &Elem, y: &Elem) -> bool {
    // NaN sorts as the largest (numpy compatibility), as in ATen's comparator.
    (x.0.is_nan() && !y.0.is_nan()) || x.0 > y.0
}

/// Indices of the k values torch.topk(values, k) selects (in no particular order).
pub fn torch_topk_indices(values: &[f32], k: usize) -> Vec<usize> {
    let n = values.len();
    let k = k.min(n);
    if k == 0 {
        return Vec::new();
    }
    let mut q: Vec<Elem> = values.iter().copied().zip(0..).collect();
    if k * 64 <= n {
        heap_select(&mut q, 0, k, n);
    } else {
        let depth = 2 * (usize::BITS - 1 - n.leading_zeros()) as usize; // 2 * floor(log2 n)
        introselect(&mut q, 0, k - 1, n, depth);
    }
    q[..k].iter().map(|e| e.1).collect()
}

/// libstdc++ `__introselect(first, nth, last, depth_limit, comp)`.
fn introselect(q: &mut [Elem], mut first: usize, nth: usize, mut last: usize, mut depth: usize) {
    while last - first > 3 {
        if depth == 0 {
            heap_select(q, first, nth + 1, last);
            q.swap(first, nth);
            return;
        }
        depth -= 1;
        let cut = partition_pivot(q, first, last);
        if cut <= nth {
            first = cut
        } else {
            last = cut
        }
    }
    insertion_sort(q, first, last);
}

/// `__unguarded_partition_pivot`: median of (first+1, mid, last-1) to first, then partition.
fn partition_pivot(q: &mut [Elem], first: usize, last: usize) -> usize {
    let mid = first + (last - first) / 2;
    move_median_to_first(q, first, first + 1, mid, last - 1);
    let (mut lo, mut hi) = (first + 1, last);
    loop {
        while greater(&q[lo], &q[first]) {
            lo += 1;
        }
        hi -= 1;
        while greater(&q[first], &q[hi]) {
            hi -= 1;
        }
        if lo >= hi {
            return lo;
        }
        q.swap(lo, hi);
        lo += 1;
    }
}

fn move_median_to_first(q: &mut [Elem], result: usize, a: usize, b: usize, c: usize) {
    let pick = if greater(&q[a], &q[b]) {
        if greater(&q[b], &q[c]) {
            b
        } else if greater(&q[a], &q[c]) {
            c
        } else {
            a
        }
    } else if greater(&q[a], &q[c]) {
        a
    } else if greater(&q[b], &q[c]) {
        c
    } else {
        b
    };
    q.swap(result, pick);
}

fn insertion_sort(q: &mut [Elem], first: usize, last: usize) {
    if first == last {
        return;
    }
    for i in first + 1..last {
        let val = q[i];
        if greater(&val, &q[first]) {
            q.copy_within(first..i, first + 1);
            q[first] = val;
        } else {
            let mut j = i;
            while greater(&val, &q[j - 1]) {
                q[j] = q[j - 1];
                j -= 1;
            }
            q[j] = val;
        }
    }
}

/// `__heap_select(first, middle, last)`: the heap [first, middle) keeps the best seen so far.
fn heap_select(q: &mut [Elem], first: usize, middle: usize, last: usize) {
    make_heap(q, first, middle);
    for i in middle..last {
        if greater(&q[i], &q[first]) {
            // __pop_heap(first, middle, i): *i <- *first, re-heap with the old *i.
            let val = q[i];
            q[i] = q[first];
            adjust_heap(q, first, 0, middle - first, val);
        }
    }
}

fn make_heap(q: &mut [Elem], first: usize, last: usize) {
    let len = last - first;
    if len < 2 {
        return;
    }
    let mut parent = (len - 2) / 2;
    loop {
        let val = q[first + parent];
        adjust_heap(q, first, parent, len, val);
        if parent == 0 {
            return;
        }
        parent -= 1;
    }
}

/// `__adjust_heap(first, hole, len, value)` followed by `__push_heap`.
fn adjust_heap(q: &mut [Elem], first: usize, mut hole: usize, len: usize, val: Elem) {
    let top = hole;
    let mut child = hole;
    while child < (len - 1) / 2 {
        child = 2 * (child + 1);
        if greater(&q[first + child], &q[first + child - 1]) {
            child -= 1;
        }
        q[first + hole] = q[first + child];
        hole = child;
    }
    if len.is_multiple_of(2) && child == (len - 2) / 2 {
        child = 2 * (child + 1);
        q[first + hole] = q[first + child - 1];
        hole = child - 1;
    }
    // __push_heap(first, hole, top, value)
    let mut parent = hole.wrapping_sub(1) / 2;
    while hole > top && greater(&q[first + parent], &val) {
        q[first + hole] = q[first + parent];
        hole = parent;
        parent = hole.wrapping_sub(1) / 2;
    }
    q[first + hole] = val;
}

#[cfg(test)]
mod tests {
    use super::torch_topk_indices;

    fn sorted(mut v: Vec<usize>) -> Vec<usize> {
        v.sort();
        v
    }

    #[test]
    fn ties_between_zero_slots_follow_libstdcxx() {
        // speci_official_task0 golden, token 1: scores [+, +, 0, 0], top 3 -> torch picks slot 3, not 2.
        assert_eq!(sorted(torch_topk_indices(&[0.2, 0.3, 0.0, 0.0], 3)), vec![0, 1, 3]);
    }

    #[test]
    fn without_ties_it_is_the_k_largest() {
        let v: Vec<f32> = (0..200).map(|i| ((i * 37) % 101) as f32 + i as f32 * 1e-3).collect();
        for k in [1, 2, 3, 5, 10, 64, 150, 200] {
            let mut order: Vec<usize> = (0..v.len()).collect();
            order.sort_by(|&a, &b| v[b].partial_cmp(&v[a]).unwrap());
            assert_eq!(sorted(torch_topk_indices(&v, k)), sorted(order[..k].to_vec()), "k = {k}");
        }
    }
}
