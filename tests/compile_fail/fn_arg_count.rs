gr::constraint! {
    pub struct Kern;
    fields { chi (conformal_factor), h_ij (symmetric, metric), K, A_ij (symmetric), Gamma^i }
    params { g }
    fn f(x, y) = x y;
    X = f(K);
}

fn main() {}
