gr::constraint! {
    pub struct Kern;
    fields { h_ij (metric), K }
    X = K;
}

fn main() {}
