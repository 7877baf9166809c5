//! Figures shaped like the paper's Figures 7 and 8, as PNG and SVG.
//! The figures, each beside what it draws; the shared drawing is `draw`.

mod bench;
pub mod draw;
pub mod paper;

pub use bench::write_bench_figure;
pub use paper::{write_campaign_figure, write_figures};
