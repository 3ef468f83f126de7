gr::constraint! {
    pub struct Kern;
    fields { chi (conformal_factor), h_ij (symmetric, metric), K, A_ij (symmetric), Gamma^i }
    params { Lambda }
    X_i = d_i Lambda;
}

fn main() {}
