gr::constraint! {
    pub struct Kern;
    fields { K, A_ij (symmetrical) }
    X = K;
}

fn main() {}
