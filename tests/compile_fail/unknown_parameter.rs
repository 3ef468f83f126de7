gr::constraint! {
    pub struct Kern;
    fields { chi (conformal_factor), h_ij (symmetric, metric), K }
    X = K - 2 Lambda;
}

fn main() {}
