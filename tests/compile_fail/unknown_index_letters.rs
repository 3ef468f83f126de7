gr::constraint! {
    pub struct Kern;
    fields { chi (conformal_factor), h_ij (symmetric, metric), K, A_ij (symmetric), Gamma^i }
    X = A_ab;
}

fn main() {}
