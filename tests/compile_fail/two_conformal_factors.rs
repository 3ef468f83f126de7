gr::constraint! {
    pub struct Kern;
    fields { chi (conformal_factor), h_ij (symmetric, metric), psi (conformal_factor) }
    X = chi psi;
}

fn main() {}
