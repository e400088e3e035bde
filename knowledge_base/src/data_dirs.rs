/// The data folders the loader reads, relative to the knowledge-base root (`network/`
/// belongs to the Bayesian network loader in `network`). Also `include!`d by `build.rs`, which
/// compiles every file under them into the binary.
pub const DATA_DIRS: [&str; 6] = [
    "profiles",
    "guidance",
    "clues",
    "scenarios",
    "prompts",
    "taxonomy",
];
