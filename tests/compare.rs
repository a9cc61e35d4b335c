//! Integration tests: compare (filled by its issue).
