gr::constraint! {
    pub struct Kern;
    fields { K }
    let a = K^2
    X = a + 1;
}

fn main() {}
