gr::macros::constraint! {
    pub struct Kern;
    fields { K, A_ij, K }
    X = K;
}

fn main() {}
