//! The `gr` command-line tool; see `gr --help` and [`gr_examples::cli`].

fn main() -> std::process::ExitCode {
    gr_examples::cli::main()
}
