gr::constraint! {
    pub struct Kern;
    fields { chi (conformal_factor), h_ij (symmetric, metric), K, A_ij (symmetric), Gamma^i }
    params { g }
    X_ij = diff(K A_ij, A);
}

fn main() {}
