gr::constraint! {
    pub struct Kern;
    fields { K }
    X = K + 1/0;
}

fn main() {}
