gr::constraint! {
    pub struct Kern;
    fields { chi (conformal_factor), h_ij (symmetric, metric), K, A_ij (symmetric), Gamma^i }
    let B_ij = chi A_ij;
    X_ijk = d_k B_ij;
}

fn main() {}
