gr::constraint! {
    pub struct Kern;
    fields { K }
    Mom1 = K;
    Mom_i = d_i K;
}

fn main() {}
