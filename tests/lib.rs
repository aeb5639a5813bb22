//! felbrake's cross-crate tests live beside this file; the library is empty.
