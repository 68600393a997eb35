//! solvr-net: see ARCHITECTURE.md.
