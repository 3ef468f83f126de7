gr::constraint! {
    pub struct Kern;
    fields { chi (conformal_factor), h_ij (symmetric, metric), K, A_ij (symmetric), Gamma^i }
    let K = chi;
    X = K;
}

fn main() {}
