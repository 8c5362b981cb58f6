//! The only file that knows Python: converts types and releases the GIL.
use pyo3::prelude::*;

#[pymodule]
fn _solver(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", spanbo_core::VERSION)?;
    Ok(())
}
