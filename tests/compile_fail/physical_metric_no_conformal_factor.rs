gr::constraint! {
    pub struct Kern;
    fields { h_ij (symmetric, metric), A_ij (symmetric) }
    X = gamma^ij A_ij;
}

fn main() {}
