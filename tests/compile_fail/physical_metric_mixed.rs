gr::constraint! {
    pub struct Kern;
    fields { chi (conformal_factor), h_ij (symmetric, metric), A_ij (symmetric) }
    X_i^j = gamma_ik A^kj + gamma^j_i;
}

fn main() {}
