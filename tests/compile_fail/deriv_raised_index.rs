gr::constraint! {
    pub struct Kern;
    fields { chi (conformal_factor), h_ij (symmetric, metric), K, A_ij (symmetric), Gamma^i }
    X^ij_k = d_k h^ij;
}

fn main() {}
