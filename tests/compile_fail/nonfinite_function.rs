gr::constraint! {
    pub struct Kern;
    fields { K }
    X = K ln(0);
}

fn main() {}
