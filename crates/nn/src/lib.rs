//! # uwdt-nn — neural-network building blocks on candle
//!
//! candle 0.11's CPU `conv2d` is the bottleneck of the paper's CNN encoder (forward and,
//! above all, backward) and its backward fails for the paper's 50 × 41 grid
//! (`shared/notes/dl-stack.md`). [`conv::conv2d`] is a candle custom op instead: im2col +
//! gemm forward, and gemm + col2im / gemm backward for the input and the weight, checked
//! against a direct convolution and finite differences (tests beside it).

pub mod conv;

pub use conv::conv2d;
