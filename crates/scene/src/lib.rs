//! Scene specs (plain data built by scripts or code) and the pipeline that runs them.
