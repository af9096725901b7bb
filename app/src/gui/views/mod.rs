//! One file per view, each an `impl ExplorerApp` block drawing it.

mod costs;
mod curves;
mod features;
mod images;
mod matchers;
