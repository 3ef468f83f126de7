gr::constraint! {
    pub struct Kern;
    fields { K }
    params { G = K }
    X = G K;
}

fn main() {}
