//! Beyond the paper (`hnet-plan`, `model.median_filter`): a k×k median of the read-out on every
//! grid it is refined on. A per-pixel read-out leaves isolated wrong matches (speckles and small
//! blobs), and a refinement step of ±R pixels cannot move them back; classical stereo filters its
//! disparity maps the same way (Hirschmüller 2008, §2.6; OpenCV's SGBM). Pixels closer than k/2 to
//! the border keep their value: there a window would be one-sided, and on the slanted ground at
//! the bottom of a road scene a one-sided median reads too far.
use tch::Tensor;

/// The `k`×`k` median (k odd) of `disp [N, 1, H, W]` at every pixel whose window lies inside the
/// map; the others, and maps smaller than one window, pass through.
pub fn median_filter(disp: &Tensor, k: i64) -> Tensor {
    let (n, _, h, w) = disp.size4().expect("[N, 1, H, W] disparity");
    let r = k / 2;
    if k < 3 || h < k || w < k {
        return disp.shallow_clone();
    }
    // [N, 1, H − 2r, W − 2r, k, k] windows → one median per interior pixel.
    // With a graph, libtorch's median (its gradient goes to the one median pixel, as training was
    // measured with); without one (inference), the same values from a selection network.
    let inner = if disp.requires_grad() {
        let windows = disp.unfold(2, k, 1).unfold(3, k, 1).reshape([n, 1, h - 2 * r, w - 2 * r, k * k]);
        windows.median_dim(4, false).0
    } else {
        let shifted: Vec<Tensor> =
            (0..k * k).map(|i| disp.narrow(2, i / k, h - 2 * r).narrow(3, i % k, w - 2 * r)).collect();
        median_by_network(&shifted)
    };
    let middle = disp.narrow(2, r, h - 2 * r);
    let rows = Tensor::cat(&[middle.narrow(3, 0, r), inner, middle.narrow(3, w - r, r)], 3);
    Tensor::cat(&[disp.narrow(2, 0, r), rows, disp.narrow(2, h - r, r)], 2)
}

/// One step of a selection network: the minimum or the maximum of two earlier values.
#[derive(Clone, Copy, Debug)]
enum Select {
    Min(usize, usize),
    Max(usize, usize),
}

/// A network of min/max steps whose last value is the median of `n` (odd) inputs, numbered
/// 0..n, with the steps' values numbered from n on. Built from Batcher's odd-even merge sort of
/// the next power of two, the extra inputs fixed at −∞ and +∞ (so their comparisons are
/// resolved here, not run) and only the steps the median depends on kept.
fn median_network(n: usize) -> Vec<Select> {
    #[derive(Clone, Copy, PartialEq)]
    enum Wire {
        NegInf,
        PosInf,
        Value(usize),
    }
    let size = n.next_power_of_two();
    let below = (size - n) / 2; // −∞ inputs; the median of the real ones then sorts to n/2 + below
    let mut wires: Vec<Wire> = (0..size)
        .map(|i| {
            if i < n {
                Wire::Value(i)
            } else if i < n + below {
                Wire::NegInf
            } else {
                Wire::PosInf
            }
        })
        .collect();
    let mut steps = Vec::new();
    let mut compare = |wires: &mut Vec<Wire>, a: usize, b: usize| {
        // After the comparison wire a holds the smaller value and wire b the larger.
        match (wires[a], wires[b]) {
            (Wire::Value(x), Wire::Value(y)) => {
                steps.push(Select::Min(x, y));
                steps.push(Select::Max(x, y));
                let k = n + steps.len();
                wires[a] = Wire::Value(k - 2);
                wires[b] = Wire::Value(k - 1);
            }
            (Wire::PosInf, _) | (_, Wire::NegInf) => wires.swap(a, b),
            _ => {}
        }
    };
    let mut p = 1;
    while p < size {
        let mut k = p;
        while k > 0 {
            let mut j = k % p;
            while j + k < size {
                for i in 0..k.min(size - j - k) {
                    if (i + j) / (2 * p) == (i + j + k) / (2 * p) {
                        compare(&mut wires, i + j, i + j + k);
                    }
                }
                j += 2 * k;
            }
            k /= 2;
        }
        p *= 2;
    }
    let Wire::Value(median) = wires[n / 2 + below] else { unreachable!("the median is a real input") };
    // Keep the steps the median depends on, renumbered in order.
    let mut needed = vec![false; n + steps.len()];
    needed[median] = true;
    for (s, step) in steps.iter().enumerate().rev() {
        if needed[n + s] {
            let (Select::Min(x, y) | Select::Max(x, y)) = *step;
            needed[x] = true;
            needed[y] = true;
        }
    }
    let mut new_index: Vec<usize> = (0..n).collect();
    let mut kept = Vec::new();
    for (s, step) in steps.iter().enumerate() {
        if needed[n + s] {
            let map = |i: usize| new_index[i];
            kept.push(match *step {
                Select::Min(x, y) => Select::Min(map(x), map(y)),
                Select::Max(x, y) => Select::Max(map(x), map(y)),
            });
            new_index.push(n + kept.len() - 1);
        } else {
            new_index.push(usize::MAX);
        }
    }
    kept
}

/// The element-wise median of `inputs` (an odd number of equal-shaped maps) by [`median_network`]:
/// only element-wise minima and maxima, which libtorch runs far faster than a median along a
/// short last dimension (5×5 windows of a 96×320 batch of 8: 63 ms by `median_dim`).
fn median_by_network(inputs: &[Tensor]) -> Tensor {
    let steps = median_network(inputs.len());
    // Each value is dropped after its last use, so at most a few dozen maps are alive at once
    // rather than every step's.
    let mut last_use = vec![usize::MAX; inputs.len() + steps.len()];
    for (s, step) in steps.iter().enumerate() {
        let (Select::Min(x, y) | Select::Max(x, y)) = *step;
        last_use[x] = s;
        last_use[y] = s;
    }
    let mut values: Vec<Option<Tensor>> = inputs.iter().map(|t| Some(t.shallow_clone())).collect();
    for (s, step) in steps.iter().enumerate() {
        let (Select::Min(x, y) | Select::Max(x, y)) = *step;
        let (a, b) = (values[x].as_ref().expect("a live input"), values[y].as_ref().expect("a live input"));
        let value = match step {
            Select::Min(..) => a.minimum(b),
            Select::Max(..) => a.maximum(b),
        };
        for i in [x, y] {
            if last_use[i] == s {
                values[i] = None;
            }
        }
        values.push(Some(value));
    }
    values.pop().flatten().expect("a network for at least one input")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn speckles_disappear_while_edges_and_borders_stay() {
        // A vertical step edge (2 px | 9 px), a wrong pixel on the border row (which the filter
        // must leave alone: its window would be one-sided), and two wrong pixels inside.
        let (h, w) = (8, 12);
        let mut v = vec![2.0f32; h * w];
        for y in 0..h {
            for x in 6..w {
                v[y * w + x] = 9.0;
            }
        }
        v[(h - 1) * w + 3] = 30.0;
        let expected = Tensor::from_slice(&v).view([1, 1, h as i64, w as i64]);
        v[3 * w + 2] = 30.0;
        v[5 * w + 9] = 0.0;
        let noisy = Tensor::from_slice(&v).view([1, 1, h as i64, w as i64]);
        let out = median_filter(&noisy, 3);
        assert_eq!(out.size(), vec![1, 1, h as i64, w as i64]);
        let diff = (out - expected).abs().max().double_value(&[]);
        assert!(diff < 1e-6, "speckles left, the edge moved or the border changed: max change {diff}");
    }

    #[test]
    fn maps_smaller_than_a_window_pass_through() {
        let t = Tensor::from_slice(&[1.0f32, 5.0, 2.0, 7.0]).view([1, 1, 2, 2]);
        assert!(median_filter(&t, 3).equal(&t));
    }

    #[test]
    fn the_network_is_the_median_for_every_window_size_ties_included() {
        tch::manual_seed(8);
        for n in [1usize, 3, 9, 25, 49] {
            for ties in [false, true] {
                let x = Tensor::rand([n as i64, 500], (tch::Kind::Float, tch::Device::Cpu));
                let x = if ties { (x * 4.0).floor() } else { x };
                let inputs: Vec<Tensor> = (0..n as i64).map(|i| x.get(i)).collect();
                let expected = x.median_dim(0, false).0;
                assert!(median_by_network(&inputs).equal(&expected), "n = {n}, ties {ties}");
            }
        }
        // Resolving the padding and pruning keep the network small: 25 inputs need fewer steps
        // than the 2 × 191 of a full 32-input sort.
        assert!(median_network(25).len() < 250, "{} steps", median_network(25).len());
    }

    #[test]
    fn with_and_without_a_graph_the_filter_gives_the_same_map() {
        tch::manual_seed(9);
        let d = (Tensor::rand([2, 1, 11, 13], (tch::Kind::Float, tch::Device::Cpu)) * 6.0).round();
        let fast = median_filter(&d, 5);
        let with_graph = median_filter(&d.set_requires_grad(true), 5);
        assert!(fast.equal(&with_graph.detach()));
    }
}
