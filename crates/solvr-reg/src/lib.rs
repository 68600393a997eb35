//! solvr-reg: see ARCHITECTURE.md.
