gr::constraint! {
    pub struct Kern;
    fields { K, B_ij }
    X = B_ij B_ij;
}

fn main() {}
