gr::constraint! {
    pub struct Kern;
    fields { K, A_ij (symmetric), K }
    X = K;
}

fn main() {}
