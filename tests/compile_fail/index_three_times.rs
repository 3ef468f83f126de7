gr::constraint! {
    pub struct Kern;
    fields { chi (conformal_factor), h_ij (symmetric, metric), K, A_ij (symmetric), Gamma^i }
    X_i = A_ij Gamma^j Gamma^j;
}

fn main() {}
