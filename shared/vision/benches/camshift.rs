// Placeholder so the workspace manifest parses until the vision bench is written.
fn main() {}
