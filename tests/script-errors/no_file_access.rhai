// expect: line 3: unknown function read_file
// Scripts have no file access: inputs are declared with load_volume/load_state.
let text = read_file("/etc/passwd");
