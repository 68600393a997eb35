//! solvr-eval: see ARCHITECTURE.md.
